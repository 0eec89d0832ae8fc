//! The path executor: runs the compiled ops live, over the rate table or by
//! prompting an operator, and checks from the data that each motion
//! happened as asked.
//!
//! Time inside a dwell is IMU time (from [`ImuState::t_s`]), never the wall
//! clock, so an accelerated simulator and a real unit run the same path.
//! A dwell starts when the engine says the unit is still.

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
            Op::Reorient { up, inner_axis } => self.reorient(*up, *inner_axis).await,
        }
    }

    fn table_error(&self, e: TableError) -> ExecError {
        if matches!(e, TableError::Aborted { .. }) && self.cancel.is_cancelled() {
            ExecError::Aborted
        } else {
            ExecError::Table(e)
        }
    }

    fn table_axis(&self, axis: TurnAxis, op: &Op) -> Result<Axis, ExecError> {
        if self.table.is_none() {
            return Err(ExecError::NoTable(format!("{op:?}")));
        }
        Ok(match axis {
            TurnAxis::Inner => Axis::Inner,
            TurnAxis::Outer | TurnAxis::Vertical => Axis::Outer,
        })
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

    async fn table_turn(&mut self, axis: TurnAxis, deg: f64, rate_deg_s: f64) -> Result<(), ExecError> {
        let op = Op::Turn { axis, deg, rate_deg_s };
        let ax = self.table_axis(axis, &op)?;
        let axis_b = self.body_axis(axis);
        let tol = 1.0 + 0.01 * deg.abs();
        let mut attempts = 0;
        loop {
            attempts += 1;
            self.activity = format!("table: turn {} {deg:+.0} deg at {rate_deg_s:.0} deg/s", axis_name(axis));
            self.publish_progress(true);
            let before = self.imu.borrow().clone();
            let cancel = self.cancel.clone();
            let t = self.table.as_deref_mut().ok_or_else(|| ExecError::NoTable(format!("{op:?}")))?;
            t.turn(ax, deg, rate_deg_s, &cancel).await.map_err(|e| self.table_error(e))?;
            // The angle counts once the unit is at rest again, as judged on
            // data from after the move: an engine that lags the table (a
            // loaded machine) would otherwise still say "still" from before
            // the turn, and the turn would be measured short.
            self.catch_up().await?;
            self.wait_still().await?;
            let after = self.imu.borrow().clone();
            let measured = axis_b.and_then(|a| self.measured_deg(&before, &after, &a));
            self.report.turns.push(TurnCheck {
                step: self.step,
                axis,
                asked_deg: deg,
                measured_deg: measured,
                attempts,
            });
            match measured {
                // The inner axis may lie along another body axis after a re-mount: its sign is not checked.
                Some(m)
                    if (if axis == TurnAxis::Inner { (m.abs() - deg.abs()).abs() } else { (m - deg).abs() }) > tol =>
                {
                    let why = format!(
                        "the {} turn of {deg:+.1} deg measured {m:+.1} deg about the axis in the IMU data",
                        axis_name(axis)
                    );
                    if attempts >= 2 {
                        if let Some(t) = self.table.as_deref_mut() {
                            t.safe_stop().await;
                        }
                        return Err(ExecError::Motion {
                            step: self.step + 1,
                            reason: format!(
                                "{why}, twice; check the mounting (is the unit slipping?) and table.inner_axis_body"
                            ),
                        });
                    }
                    tracing::warn!("{why}: repeating the turn once");
                    self.hub.publish(Message::warning(format!("step {}: {why}; repeating the turn", self.step + 1)));
                }
                None => {
                    tracing::warn!(
                        step = self.step,
                        "turn not checked against the IMU data (data gap or no level reference)"
                    );
                    return Ok(());
                }
                _ => return Ok(()),
            }
        }
    }

    async fn operator_turn(&mut self, deg: f64, rate_deg_s: f64) -> Result<(), ExecError> {
        let axis_b = self.body_axis(TurnAxis::Vertical);
        let tol = 10.0 + 0.05 * deg.abs();
        let mut asked = deg;
        let mut total_measured = 0.0;
        let mut attempts = 0;
        loop {
            attempts += 1;
            let dir = if asked >= 0.0 { "counter-clockwise" } else { "clockwise" };
            let secs = asked.abs() / rate_deg_s.abs().max(1e-6);
            let text = format!(
                "step {}: turn the unit {:.0} deg {dir} (seen from above) about the vertical, at about {rate_deg_s:.0} deg/s ({secs:.0} s), then hold it still and confirm",
                self.step + 1,
                asked.abs()
            );
            self.activity = format!("operator: turn {asked:+.0} deg about the vertical");
            let before = self.imu.borrow().clone();
            let op = Op::Turn { axis: TurnAxis::Vertical, deg: asked, rate_deg_s };
            self.prompt(text, &op, None, Some(asked), Some(rate_deg_s)).await?;
            self.catch_up().await?;
            self.wait_still().await?;
            let after = self.imu.borrow().clone();
            let measured = axis_b.and_then(|a| self.measured_deg(&before, &after, &a));
            self.report.turns.push(TurnCheck {
                step: self.step,
                axis: TurnAxis::Vertical,
                asked_deg: asked,
                measured_deg: measured,
                attempts,
            });
            let Some(m) = measured else { return Ok(()) };
            total_measured += m;
            let missing = deg - total_measured;
            if missing.abs() <= tol {
                return Ok(());
            }
            if attempts >= 2 {
                return Err(ExecError::Motion {
                    step: self.step + 1,
                    reason: format!("asked for a turn of {deg:+.0} deg about the vertical, the IMU measured {total_measured:+.0} deg, also after one correction"),
                });
            }
            self.hub.publish(Message::warning(format!(
                "step {}: the turn measured {m:+.0} deg, asked {deg:+.0} deg: turn {missing:+.0} deg more",
                self.step + 1
            )));
            asked = missing;
        }
    }

    /// Stage 1: one position, re-measured while it is bad (up to
    /// `stage1.max_remeasure` times), then refused with the reason.
    async fn stage1_position(&mut self, moves: &[Op], dwell_s: f64) -> Result<(), ExecError> {
        let label0 = format!("P{:02}", self.step + 1);
        let max = self.cfg.stage1.max_remeasure;
        let mut why = String::new();
        for attempt in 0..=max {
            let label = if attempt == 0 { label0.clone() } else { format!("{label0}r{attempt}") };
            if attempt > 0 {
                tracing::warn!(position = %label0, attempt, "{why}: re-measuring the position");
                self.hub.publish(Message::warning(format!(
                    "position {label0}: {why}; re-commanding and measuring it again ({attempt} of {max})"
                )));
                self.report.remeasured.push(Remeasure { position: label0.clone(), reason: why.clone() });
                // A faulted axis is reset and set up again (the client stopped the table).
                let axes = self.table_axes();
                if let Some(t) = self.table.as_deref_mut() {
                    t.prepare(axes).await?;
                }
            }
            match self.stage1_attempt(moves, dwell_s, &label).await {
                Ok(None) => return Ok(()),
                Ok(Some(w)) => why = w,
                // The table refused, faulted or stalled: worth another try; a lost link is not.
                Err(ExecError::Table(e)) if !e.is_link_error() && !matches!(e, TableError::Aborted { .. }) => {
                    why = e.to_string()
                }
                Err(e) => return Err(e),
            }
        }
        if let Some(t) = self.table.as_deref_mut() {
            t.safe_stop().await;
        }
        Err(ExecError::Motion {
            step: self.step + 1,
            reason: format!(
                "stage-1 position {label0}{} is still bad after {max} re-measurement(s) (stage1.max_remeasure): {why}; \
                 check that the unit is bolted down and nothing touches the table, clear any table fault, then run stage 1 again \
                 (the raw capture of the positions measured so far is kept)",
                self.cfg
                    .stage1
                    .positions
                    .get(self.step)
                    .map(|p| format!(" (inner {} deg, outer {} deg)", p.inner_deg, p.outer_deg))
                    .unwrap_or_default()
            ),
        })
    }

    /// Command the position, confirm it, read it back, dwell; `Some(why)`
    /// when the table or the data says the measurement is bad.
    async fn stage1_attempt(&mut self, moves: &[Op], dwell_s: f64, label: &str) -> Result<Option<String>, ExecError> {
        for op in moves {
            self.run_op(op).await?;
        }
        let two_axes = self.cfg.table.axes >= 2;
        let (shared, c0, spec) = match (&self.stage1, self.cfg.stage1.positions.get(self.step)) {
            (Some((sh, c0s)), Some(spec)) if self.step < c0s.len() => (sh.clone(), c0s[self.step], spec.clone()),
            _ => {
                return Err(ExecError::Motion {
                    step: self.step + 1,
                    reason: "the path is not the [stage1] positions".into(),
                })
            }
        };
        // The table-reported attitude: the angles read back once in position.
        let Some(t) = self.table.as_deref_mut() else {
            return Err(ExecError::NoTable("stage 1 (table-reported attitudes)".into()));
        };
        let inner = if two_axes { Some(t.position_deg(Axis::Inner).await?) } else { None };
        let outer = t.position_deg(Axis::Outer).await?;
        for (ax, read, asked) in [(Axis::Inner, inner, spec.inner_deg), (Axis::Outer, Some(outer), spec.outer_deg)] {
            if let Some(r) = read {
                let off = station_drivers::table::client::short_delta(asked, r);
                if off.abs() > 0.01 {
                    return Ok(Some(format!(
                        "the rate table reports axis {ax} at {r:.4} deg, {off:+.4} deg from the commanded {asked} deg"
                    )));
                }
            }
        }
        let c = crate::stage1::table_attitude(&c0, inner.unwrap_or(spec.inner_deg), outer);
        self.activity = format!("{label}: dwell {dwell_s:.0} s (waiting for still)");
        self.publish_progress(true);
        self.catch_up().await?;
        // A unit that does not come to rest here is a bad position too.
        match self.wait_still().await {
            Ok(()) => {}
            Err(ExecError::Motion { reason, .. }) => return Ok(Some(reason)),
            Err(e) => return Err(e),
        }
        let t0 = self.imu.borrow().t_s;
        let rows = [0, 1, 2].map(|r| [0, 1, 2].map(|k| c[(r, k)]));
        let pos = Stage1Position {
            label: label.to_string(),
            t_start_s: t0,
            t_end_s: t0 + dwell_s,
            c_b_n: rows,
            inner_deg: inner,
            outer_deg: Some(outer),
        };
        shared.lock().unwrap_or_else(|e| e.into_inner()).pending.push(pos);
        self.activity = format!("{label}: dwell {dwell_s:.0} s");
        self.publish_progress(true);
        match self.wait_imu_time(dwell_s).await {
            Ok(()) => {}
            Err(ExecError::Imu(why)) if !why.starts_with("no IMU") => return Ok(Some(why)),
            Err(e) => return Err(e),
        }
        // The table held still and in position all along?
        if let Some(t) = self.table.as_deref_mut() {
            let axes: &[Axis] = if two_axes { &[Axis::Inner, Axis::Outer] } else { &[Axis::Outer] };
            for &ax in axes {
                let st = t.status(ax).await?;
                if st.fault {
                    t.safe_stop().await;
                    return Ok(Some(format!("rate table axis {ax} latched a fault during the dwell")));
                }
                if !st.in_position {
                    return Ok(Some(format!("rate table axis {ax} left its position during the dwell")));
                }
            }
        }
        // The data's verdict, once the engine has the whole dwell.
        loop {
            if let Some(v) = shared.lock().unwrap_or_else(|e| e.into_inner()).verdicts.get(label) {
                return Ok(v.clone());
            }
            self.next_state().await?;
        }
    }

    fn table_axes(&self) -> &'static [Axis] {
        if self.cfg.table.axes >= 2 {
            &[Axis::Inner, Axis::Outer]
        } else {
            &[Axis::Outer]
        }
    }

    async fn reorient(&mut self, up: BodyAxis, inner_axis: Option<BodyAxis>) -> Result<(), ExecError> {
        // Mixed mode: the table goes to its mount position, then servo off
        // and interlocks open before anyone touches it.
        let on_table = self.table.is_some();
        if on_table {
            self.activity = "table: to the mount position for a re-mount".into();
            self.publish_progress(true);
            let cancel = self.cancel.clone();
            let axes = self.table_axes();
            let rate = self.cfg.table.rate_limit_deg_s.min(20.0);
            for &ax in axes {
                let t = self.table.as_deref_mut().ok_or_else(|| ExecError::NoTable("re-mount".into()))?;
                t.move_to(ax, 0.0, rate, &cancel).await.map_err(|e| self.table_error(e))?;
            }
            if let Some(t) = self.table.as_deref_mut() {
                t.shutdown().await;
            }
        }
        let r = self.reorient_prompted(up, inner_axis, on_table).await;
        if on_table {
            let axes = self.table_axes();
            if let Some(t) = self.table.as_deref_mut() {
                if r.is_ok() {
                    t.prepare(axes).await?;
                }
            }
        }
        r
    }

    async fn reorient_prompted(
        &mut self,
        up: BodyAxis,
        inner_axis: Option<BodyAxis>,
        on_table: bool,
    ) -> Result<(), ExecError> {
        for attempt in 1..=2 {
            let text = if on_table {
                let along =
                    inner_axis.map(|a| format!(" and its {} axis along the inner axis", a.name())).unwrap_or_default();
                format!(
                    "step {}: the table is off at its mount position: re-mount the unit with its {} face up{along}, stand clear, then confirm",
                    self.step + 1,
                    up.name()
                )
            } else {
                format!(
                    "step {}: put the unit on the leveled base with its {} face up, then hold it still and confirm",
                    self.step + 1,
                    up.name()
                )
            };
            self.activity = format!("operator: {} face up", up.name());
            self.prompt(text, &Op::Reorient { up, inner_axis }, Some(up.name().to_string()), None, None).await?;
            self.catch_up().await?;
            self.wait_still().await?;
            // Check the face from gravity over a short still window.
            let a = self.imu.borrow().clone();
            self.wait_imu_time(1.0).await?;
            let b = self.imu.borrow().clone();
            let Some(f) = self.mean_force(&a, &b) else { return Ok(()) };
            let want = Vector3::from(up.vector());
            let angle_deg = f.angle(&want).to_degrees();
            if angle_deg < 20.0 {
                return Ok(());
            }
            let why = format!("the unit is not {} up: its up direction is {angle_deg:.0} deg away from it", up.name());
            if attempt == 2 {
                return Err(ExecError::Motion { step: self.step + 1, reason: why });
            }
            self.hub.publish(Message::warning(format!("step {}: {why}; try again", self.step + 1)));
        }
        Ok(())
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

    async fn prompt(
        &mut self,
        text: String,
        op: &Op,
        up: Option<String>,
        turn_deg: Option<f64>,
        rate_deg_s: Option<f64>,
    ) -> Result<(), ExecError> {
        let id = self.hub.next_prompt_id();
        let prompt = Prompt { run: self.run_id, id, step: self.step, text, confirm: true, up, turn_deg, rate_deg_s };
        self.publish_progress(true);
        if let Some(h) = self.hands {
            h.perform(op);
        }
        let t_prompt = self.imu.borrow().t_s;
        let hub = self.hub.clone();
        hub.prompt_and_wait(prompt, &self.cancel).await.ok_or(ExecError::Aborted)?;
        // A confirm may come before the motion is over (or even began, from a
        // script): the step is done once the unit moved and is still again.
        self.wait_moved_since(t_prompt).await
    }

    async fn wait_moved_since(&mut self, t_prompt: f64) -> Result<(), ExecError> {
        let t0 = self.imu.borrow().t_s;
        let limit = self.cfg.control.stillness_timeout_s;
        loop {
            let s = self.imu.borrow().clone();
            if s.last_motion_t_s >= t_prompt {
                return Ok(());
            }
            if s.t_s - t0 > limit {
                tracing::warn!(step = self.step, "confirmed, but no motion was seen since the prompt");
                return Ok(()); // the motion check says what is wrong
            }
            self.next_state().await?;
        }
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
