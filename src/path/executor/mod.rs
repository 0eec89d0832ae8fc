//! The path executor: runs the compiled ops live, over the rate table or by
//! prompting an operator, and checks from the data that each motion
//! happened as asked.
//!
//! Time inside a dwell is IMU time (from [`ImuState::t_s`]), never the wall
//! clock, so an accelerated simulator and a real unit run the same path.
//! A dwell starts when the engine says the unit is still.
//!
//! This file holds the run loop and what every motion shares (dwells,
//! stillness, the IMU state, progress); the motions themselves are in
//! `table` (turns on the rate table), `operator` (prompted turns and
//! re-mounts) and `stage1` (the accelerometer positions).

mod operator;
mod stage1;
mod table;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::{Matrix3, Vector3};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use station_drivers::table::{Axis, TableClient, TableError};

use crate::config::Config;
use crate::control::{Hub, Message, Progress, Prompt, RunMode};
use crate::path::{compile, BodyAxis, Op, TurnAxis};
use crate::stage1::Stage1Position;

/// Stage 1 live: what the executor and the engine thread share. The
/// executor starts each position's dwell (`pending`, in run time:
/// [`ImuState::t_s`]); the engine thread adds it to its stage-1 accumulator
/// before the dwell's data arrives, records it in the recording's time base
/// (`recorded`: the capture sidecar's `stage1_positions`) and, once the
/// dwell's data is in, gives the data's verdict (`verdicts`: `None` still
/// and steady, `Some(why)` the unit moved).
#[derive(Debug, Default)]
pub struct Stage1Live {
    pub pending: Vec<Stage1Position>,
    pub recorded: Vec<Stage1Position>,
    pub verdicts: BTreeMap<String, Option<String>>,
}

pub type Stage1Shared = Arc<Mutex<Stage1Live>>;

/// How many samples the IMU source has delivered so far (read by the
/// sample loop, or queued for it), to compare with [`ImuState::samples`]:
/// the data the engine has judged lags the table's own report by the
/// samples in between.
pub struct InFlight {
    received: Arc<std::sync::atomic::AtomicU64>,
    source: tokio::sync::mpsc::WeakSender<station_drivers::imu::Sample>,
}

impl InFlight {
    pub fn new(
        received: Arc<std::sync::atomic::AtomicU64>,
        source: tokio::sync::mpsc::WeakSender<station_drivers::imu::Sample>,
    ) -> Self {
        Self { received, source }
    }

    /// Samples delivered so far (an upper bound when racing the sample loop).
    pub fn delivered(&self) -> u64 {
        let queued = self.source.upgrade().map_or(0, |tx| tx.max_capacity() - tx.capacity());
        self.received.load(std::sync::atomic::Ordering::Relaxed) + queued as u64
    }
}

/// A stage-1 position measured again, and why.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Remeasure {
    pub position: String,
    pub reason: String,
}

/// What the sample loop knows, published after every batch of samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImuState {
    /// IMU time since the first sample of the run, s (unwrapped clock).
    pub t_s: f64,
    pub samples: u64,
    pub lost_samples: u64,
    /// The engine's latest stillness verdict.
    pub still: bool,
    /// IMU time of the last "not still" verdict (negative: none yet).
    pub last_motion_t_s: f64,
    /// Running sums of the raw counts since the start of the run (exact).
    pub gyro_sum: [i64; 3],
    pub accel_sum: [i64; 3],
    /// The IMU link is up.
    pub connected: bool,
    /// How many times the link was lost so far.
    pub outages: u64,
    /// Bytes the IMU source has read (its last report).
    pub bytes_received: u64,
    /// The raw capture could not be written (disk full, read-only): the run
    /// stops, since its final numbers come from replaying that capture.
    pub capture_failed: Option<String>,
}

/// Something that moves the unit when an operator is prompted: the
/// simulated operator in a dry run. A real operator needs none.
pub trait OperatorHands: Send + Sync {
    /// Start doing what `op` asks (a `Reorient` or a vertical `Turn`).
    fn perform(&self, op: &Op);
}

#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("aborted")]
    Aborted,
    #[error("{0}")]
    Imu(String),
    #[error("the raw capture could not be written ({0}): the run stops, as its result would be computed from that capture; free space in capture.dir (or point it at a writable disk) and run again")]
    Capture(String),
    #[error("step {step}: {reason}")]
    /// `step` is 1-based, as the prompts say it.
    Motion { step: usize, reason: String },
    #[error("the path needs a rate table for `{0}`, but table.kind = \"none\"; use an operator path (steps with `up`, turns about \"vertical\")")]
    NoTable(String),
}

/// What the run did, per turn (goes into the result's `run` map).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ExecReport {
    pub turns: Vec<TurnCheck>,
    pub dwell_restarts: u32,
    pub outages: u64,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub remeasured: Vec<Remeasure>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct TurnCheck {
    pub step: usize,
    pub axis: TurnAxis,
    pub asked_deg: f64,
    /// From the gyro counts about the axis; `None` when the IMU data had a gap.
    pub measured_deg: Option<f64>,
    pub attempts: u32,
}

pub struct Executor<'a> {
    cfg: &'a Config,
    mode: RunMode,
    run_id: i64,
    table: Option<&'a mut TableClient>,
    imu: watch::Receiver<ImuState>,
    hub: Arc<Hub>,
    cancel: CancellationToken,
    hands: Option<&'a dyn OperatorHands>,
    ops: Vec<Op>,
    nominal_s: Vec<f64>,
    total_s: f64,
    op_index: usize,
    step: usize,
    step_name: String,
    steps: usize,
    activity: String,
    /// The body-frame up direction measured in the last dwell.
    up_body: Option<Vector3<f64>>,
    report: ExecReport,
    last_progress: Option<tokio::time::Instant>,
    /// IMU time when the current op started.
    op_t0_s: f64,
    /// Stage 1: the link to the engine thread, and each position's mount
    /// `C_0` (for the attitude the table's read-back angles imply).
    stage1: Option<(Stage1Shared, Vec<Matrix3<f64>>)>,
    in_flight: Option<InFlight>,
}

fn op_nominal_s(op: &Op) -> f64 {
    crate::path::nominal_duration_s(std::slice::from_ref(op))
}

impl<'a> Executor<'a> {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &'a Config,
        mode: RunMode,
        run_id: i64,
        table: Option<&'a mut TableClient>,
        imu: watch::Receiver<ImuState>,
        hub: Arc<Hub>,
        cancel: CancellationToken,
        hands: Option<&'a dyn OperatorHands>,
    ) -> Self {
        let ops = compile(&cfg.path, &cfg.table);
        let nominal_s: Vec<f64> = ops.iter().map(op_nominal_s).collect();
        let total_s = nominal_s.iter().sum();
        Self {
            cfg,
            mode,
            run_id,
            table,
            imu,
            hub,
            cancel,
            hands,
            ops,
            nominal_s,
            total_s,
            op_index: 0,
            step: 0,
            step_name: "alignment".into(),
            steps: cfg.path.steps.len(),
            activity: String::new(),
            up_body: None,
            report: ExecReport::default(),
            last_progress: None,
            op_t0_s: 0.0,
            stage1: None,
            in_flight: None,
        }
    }

    /// Run the path as stage 1 (`cfg.path` is `cfg.stage1.path()`): each
    /// position is commanded, confirmed in position, read back, dwelt at and
    /// judged from the data; a bad one is re-measured up to
    /// `stage1.max_remeasure` times, then refused by name.
    /// Tell the executor how far the IMU data has got, so that a dwell
    /// after a move starts on data from after the move (at a high
    /// simulator speedup the engine's verdicts lag the table's report).
    pub fn with_in_flight(mut self, in_flight: InFlight) -> Self {
        self.in_flight = Some(in_flight);
        self
    }

    pub fn with_stage1(mut self, shared: Stage1Shared) -> Self {
        let nominal = crate::stage1::nominal_attitudes(&self.cfg.stage1, &self.cfg.table);
        // C_0 = (Rot(Up, outer) Rot(North, inner))^T C_nominal: the mount of
        // each position, whatever re-mounts came before it.
        let c0s = self
            .cfg
            .stage1
            .positions
            .iter()
            .zip(nominal)
            .map(|(p, c)| crate::stage1::table_attitude(&Matrix3::identity(), p.inner_deg, p.outer_deg).transpose() * c)
            .collect();
        self.stage1 = Some((shared, c0s));
        self
    }

    /// The path's nominal IMU duration, s.
    pub fn nominal_duration_s(&self) -> f64 {
        self.total_s
    }

    /// Run every op. On any error the table has already been stopped.
    pub async fn run(mut self) -> Result<ExecReport, ExecError> {
        let axes = self.table_axes();
        if let Some(t) = self.table.as_deref_mut() {
            t.prepare(axes).await?;
        }
        let ops = self.ops.clone();
        let mut result = Ok(());
        let mut i = 0;
        while i < ops.len() {
            let op = &ops[i];
            self.op_index = i;
            self.op_t0_s = self.imu.borrow().t_s;
            if self.cancel.is_cancelled() {
                result = Err(ExecError::Aborted);
                break;
            }
            let r = match op {
                // Stage 1: a position is its moves and the dwell after them, as one.
                Op::MoveTo { .. } if self.stage1.is_some() => {
                    let j = i + ops[i..].iter().take_while(|o| matches!(o, Op::MoveTo { .. })).count();
                    match ops.get(j) {
                        Some(Op::Dwell { seconds }) => {
                            let moves = ops[i..j].to_vec();
                            i = j;
                            self.stage1_position(&moves, *seconds).await
                        }
                        _ => self.run_op(op).await,
                    }
                }
                _ => self.run_op(op).await,
            };
            if let Err(e) = r {
                result = Err(e);
                break;
            }
            i += 1;
        }
        if let Some(t) = self.table.as_deref_mut() {
            t.shutdown().await;
        }
        self.report.outages = self.imu.borrow().outages;
        result.map(|()| {
            self.op_index = self.ops.len();
            self.publish_progress(true);
            self.report
        })
    }

    async fn run_op(&mut self, op: &Op) -> Result<(), ExecError> {
        match op {
            Op::StepStart { index, name } => {
                self.step = *index;
                self.step_name = name.clone();
                tracing::info!(step = index, %name, "step");
                self.activity = "starting".into();
                self.publish_progress(true);
                Ok(())
            }
            Op::Dwell { seconds } => self.dwell(*seconds).await,
            Op::MoveTo { axis, deg, rate_deg_s } => {
                let ax = self.table_axis(*axis, op)?;
                self.activity = format!("table: {} axis to {deg:.1} deg", axis_name(*axis));
                self.publish_progress(true);
                let cancel = self.cancel.clone();
                let t = self.table.as_deref_mut().ok_or_else(|| ExecError::NoTable(format!("{op:?}")))?;
                t.move_to(ax, *deg, *rate_deg_s, &cancel).await.map_err(|e| self.table_error(e))?;
                Ok(())
            }
            // A vertical turn is the operator's, unless a table does the whole path.
            Op::Turn { axis: TurnAxis::Vertical, deg, rate_deg_s }
                if !(self.mode == RunMode::Table && self.table.is_some()) =>
            {
                self.operator_turn(*deg, *rate_deg_s).await
            }
            Op::Turn { axis, deg, rate_deg_s } => self.table_turn(*axis, *deg, *rate_deg_s).await,
            Op::Reorient { up, inner_axis, mark_axis } => self.reorient(*up, *inner_axis, *mark_axis).await,
        }
    }

    /// The rotation axis in body axes, for the motion check.
    fn body_axis(&self, axis: TurnAxis) -> Option<Vector3<f64>> {
        match axis {
            TurnAxis::Inner => Some(Vector3::from(self.cfg.table.inner_axis_body)),
            TurnAxis::Outer | TurnAxis::Vertical => self.up_body,
        }
        .and_then(|v| v.try_normalize(1e-12))
    }

    /// Degrees turned about `axis_b` between two states, from the gyro
    /// counts; `None` if the link dropped in between.
    fn measured_deg(&self, a: &ImuState, b: &ImuState, axis_b: &Vector3<f64>) -> Option<f64> {
        if a.outages != b.outages || !b.connected {
            return None;
        }
        let w = self.cfg.imu.gyro_pulse_arcsec;
        let d: Vector3<f64> = Vector3::from_fn(|i, _| (b.gyro_sum[i] - a.gyro_sum[i]) as f64 * w[i] / 3600.0);
        let along = d.dot(axis_b);
        // About an axis fixed in the body, the integrated rate vector is the
        // rotation itself: after a re-mount the inner axis lies along another
        // body axis, so fall back on its length (the sign from the projection).
        if along.abs() >= 0.95 * d.norm() {
            Some(along)
        } else {
            Some(d.norm().copysign(along))
        }
    }

    /// Mean specific force direction (body axes) between two states.
    fn mean_force(&self, a: &ImuState, b: &ImuState) -> Option<Vector3<f64>> {
        if a.outages != b.outages || b.samples <= a.samples {
            return None;
        }
        let w = self.cfg.imu.accel_pulse_m_s;
        let f: Vector3<f64> = Vector3::from_fn(|i, _| (b.accel_sum[i] - a.accel_sum[i]) as f64 * w[i]);
        f.try_normalize(1e-12)
    }

    /// Wait for the engine's "still", then `seconds` of IMU time. A data
    /// gap restarts the dwell (the engine re-aligns on it).
    async fn dwell(&mut self, seconds: f64) -> Result<(), ExecError> {
        self.catch_up().await?;
        loop {
            self.activity = format!("dwell {seconds:.0} s (waiting for still)");
            self.wait_still().await?;
            self.activity = format!("dwell {seconds:.0} s");
            let start = self.imu.borrow().clone();
            match self.wait_imu_time(seconds).await {
                Ok(()) => {
                    let end = self.imu.borrow().clone();
                    if let Some(f) = self.mean_force(&start, &end) {
                        self.up_body = Some(f);
                    }
                    return Ok(());
                }
                Err(ExecError::Imu(why)) if self.report.dwell_restarts < 10 && !why.starts_with("no IMU") => {
                    self.report.dwell_restarts += 1;
                    tracing::warn!("{why}: restarting the dwell");
                    self.hub.publish(Message::warning(format!("{why}; the dwell restarts when the data is back")));
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The move is done now, by the table's (or the operator's) word; the
    /// data the engine has judged may be from before it (queued behind):
    /// wait until it has seen what the source had delivered by now.
    async fn catch_up(&mut self) -> Result<(), ExecError> {
        if let Some(target) = self.in_flight.as_ref().map(InFlight::delivered) {
            while self.imu.borrow().samples < target {
                self.next_state().await?;
            }
        }
        Ok(())
    }

    /// Until the engine says still (IMU-time timeout), riding out outages.
    async fn wait_still(&mut self) -> Result<(), ExecError> {
        let t0 = self.imu.borrow().t_s;
        let limit = self.cfg.control.stillness_timeout_s;
        loop {
            let s = self.next_state().await?;
            if s.connected && s.still {
                return Ok(());
            }
            if s.connected && s.t_s - t0 > limit {
                return Err(ExecError::Motion {
                    step: self.step + 1,
                    reason: format!("the unit did not come to rest within {limit:.0} s (control.stillness_timeout_s); is something vibrating or moving it?"),
                });
            }
        }
    }

    /// Until `seconds` of IMU time have passed; an outage is an `Imu` error.
    async fn wait_imu_time(&mut self, seconds: f64) -> Result<(), ExecError> {
        let s0 = self.imu.borrow().clone();
        loop {
            let s = self.next_state().await?;
            if s.outages != s0.outages || !s.connected {
                return Err(ExecError::Imu("the IMU link dropped during a dwell".into()));
            }
            if s.t_s - s0.t_s >= seconds {
                return Ok(());
            }
        }
    }

    /// The next IMU state; fails when the IMU stays silent too long.
    async fn next_state(&mut self) -> Result<ImuState, ExecError> {
        let timeout = Duration::from_secs_f64(self.cfg.control.imu_lost_timeout_s);
        let cancel = self.cancel.clone();
        let got = tokio::select! {
            _ = cancel.cancelled() => return Err(ExecError::Aborted),
            r = tokio::time::timeout(timeout, self.imu.changed()) => r,
        };
        match got {
            Err(_) => {
                let s = self.imu.borrow().clone();
                let t = timeout.as_secs_f64();
                Err(ExecError::Imu(match (s.connected, s.samples, s.bytes_received) {
                    (false, _, _) => format!(
                        "no IMU data for {t:.0} s (control.imu_lost_timeout_s): the IMU port is gone; check the IMU cable and power"
                    ),
                    (true, 0, 0) => format!(
                        "no IMU data for {t:.0} s since the port opened (control.imu_lost_timeout_s): not a byte; check that the unit is powered, the cable, and TX/RX wiring"
                    ),
                    (true, 0, b) => format!(
                        "{b} bytes from the IMU in {t:.0} s, 0 valid frames: check interface.serial.baud (and that the unit sends ICD frames)"
                    ),
                    (true, _, _) => format!(
                        "no IMU data for {t:.0} s (control.imu_lost_timeout_s); check the IMU cable and power"
                    ),
                }))
            }
            Ok(Err(_)) => Err(ExecError::Imu("the IMU sample loop stopped".into())),
            Ok(Ok(())) => {
                let s = self.imu.borrow().clone();
                if let Some(why) = s.capture_failed {
                    if let Some(t) = self.table.as_deref_mut() {
                        t.safe_stop().await;
                    }
                    return Err(ExecError::Capture(why));
                }
                self.publish_progress(false);
                Ok(s)
            }
        }
    }

    fn publish_progress(&mut self, force: bool) {
        let now = tokio::time::Instant::now();
        if !force && self.last_progress.is_some_and(|t| now.duration_since(t) < Duration::from_millis(200)) {
            return;
        }
        self.last_progress = Some(now);
        let s = self.imu.borrow().clone();
        let i = self.op_index.min(self.ops.len());
        let in_op = if i < self.ops.len() { (s.t_s - self.op_t0_s).clamp(0.0, self.nominal_s[i]) } else { 0.0 };
        let done: f64 = self.nominal_s[..i].iter().sum::<f64>() + in_op;
        let fraction = if self.total_s > 0.0 { (done / self.total_s).clamp(0.0, 1.0) } else { 1.0 };
        let p = Progress {
            run: self.run_id,
            step: self.step,
            steps: self.steps,
            step_name: self.step_name.clone(),
            activity: self.activity.clone(),
            fraction,
            elapsed_s: s.t_s,
            remaining_s: (self.total_s - done).max(0.0),
            samples: s.samples,
            lost_samples: s.lost_samples,
        };
        self.hub.publish(Message::Progress(p));
    }
}

fn axis_name(a: TurnAxis) -> &'static str {
    match a {
        TurnAxis::Outer => "outer",
        TurnAxis::Inner => "inner",
        TurnAxis::Vertical => "vertical",
    }
}
