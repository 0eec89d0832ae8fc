//! The live side of a run on its own thread: the engine (stage 2), the
//! stage-1 accumulator (stage 1) or a verification's front-end
//! (`verify.rs`), each a [`LiveSide`] that [`feed`] gives the sample
//! loop's [`ToEngine`] messages, telling the executor what the data shows
//! ([`ImuState`]).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, watch};

use station_drivers::imu::Sample;

use crate::config::Config;
use crate::control::{Estimate, Hub, Message};
use crate::engine::{Engine, Event};
use crate::path::executor::{ImuState, Stage1Shared};
use crate::result::CalibrationResult;
use crate::stage1::Stage1Error;

use super::source::{ImuClock, ToEngine};

/// Data this long past a dwell's end is in before its verdict is given
/// (covers the front-end's filter delay).
const VERDICT_MARGIN_S: f64 = 1.0;

/// A source report's effect on the executor's view (`st`); false when it
/// must not wake the executor. Only a change does: a periodic report that
/// looked like data would keep a silent port from ever timing out
/// (`control.imu_lost_timeout_s`).
pub(super) fn note_source(st: &mut ImuState, state_tx: &watch::Sender<ImuState>, msg: ToEngine) -> bool {
    match msg {
        ToEngine::Samples(_) => true,
        ToEngine::Link { connected } => {
            if connected == st.connected {
                return false;
            }
            if !connected {
                st.outages += 1;
            }
            st.connected = connected;
            true
        }
        ToEngine::CaptureFailed(why) => {
            st.capture_failed = Some(why);
            true
        }
        ToEngine::Stats { lost_samples, bytes } => {
            st.bytes_received = bytes;
            if st.lost_samples == lost_samples {
                // Bytes alone are no data: kept for the timeout's message, no wake-up.
                state_tx.send_if_modified(|s| {
                    s.bytes_received = bytes;
                    false
                });
                return false;
            }
            st.lost_samples = lost_samples;
            true
        }
    }
}

/// What the executor sees of a batch the engine (or the stage-1
/// accumulator) has just taken: IMU time, the sample count, the count sums
/// its turn checks use, and the stillness verdict.
pub(super) fn note_batch(
    st: &mut ImuState,
    clock: &mut ImuClock,
    batch: &[Sample],
    still: bool,
    processed: &AtomicU64,
) {
    for s in batch {
        st.t_s = clock.push(s.t_us);
        for i in 0..3 {
            st.gyro_sum[i] += s.gyro_counts[i] as i64;
            st.accel_sum[i] += s.accel_counts[i] as i64;
        }
    }
    st.samples += batch.len() as u64;
    st.still = still;
    if !still {
        st.last_motion_t_s = st.t_s;
    }
    processed.fetch_add(batch.len() as u64, Ordering::Relaxed);
}

/// Why a live thread stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Engine(#[from] crate::engine::EngineError),
    #[error(transparent)]
    Stage1(#[from] crate::stage1::Stage1Error),
    #[error(transparent)]
    FrontEnd(#[from] crate::engine::frontend::FrontEndError),
}

/// What a live thread does with the samples (the engine, the stage-1
/// accumulator, a verification's front-end); [`feed`] is the loop around it.
pub(super) trait LiveSide {
    type Error;
    /// Take one batch; false when nothing was taken (the executor is not woken).
    fn take(&mut self, batch: &[Sample]) -> Result<bool, Self::Error>;
    /// Whether the unit is still, after the batches taken so far.
    fn is_still(&self) -> bool;
    /// After a batch, once the executor's view has reached run time `t_s`.
    fn after_batch(&mut self, _t_s: f64) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// The one loop of every live thread: the sample loop's [`ToEngine`]
/// messages in, until it closes; the executor's view ([`ImuState`]) out,
/// on every batch and on every change the source reports.
pub(super) fn feed<L: LiveSide>(
    live: &mut L,
    mut rx: mpsc::Receiver<ToEngine>,
    state_tx: &watch::Sender<ImuState>,
    processed: &AtomicU64,
) -> Result<(), L::Error> {
    let mut st = ImuState { connected: true, last_motion_t_s: -1.0, ..Default::default() };
    let mut clock = ImuClock::default();
    while let Some(msg) = rx.blocking_recv() {
        match msg {
            ToEngine::Samples(batch) => {
                if !live.take(&batch)? {
                    continue;
                }
                note_batch(&mut st, &mut clock, &batch, live.is_still(), processed);
                live.after_batch(st.t_s)?;
            }
            other => {
                if !note_source(&mut st, state_tx, other) {
                    continue;
                }
            }
        }
        state_tx.send_replace(st.clone());
    }
    Ok(())
}

/// Stage 1's live side: the stage-1 accumulator (stillness with the gyros
/// off, the per-position averages) over the live samples; positions from
/// the executor in, verdicts out.
struct Stage1Side {
    acc: crate::stage1::Stage1Accumulator,
    shared: Stage1Shared,
    /// The accumulator's (the recording's) time of run time 0: the first sample's clock.
    t_first_s: Option<f64>,
    /// Positions judged so far.
    judged: usize,
}

impl Stage1Side {
    /// Positions started since the last batch, before their data.
    fn take_pending(&mut self, t_first_s: f64) -> Result<(), Stage1Error> {
        let mut sh = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        for mut p in std::mem::take(&mut sh.pending) {
            p.t_start_s += t_first_s;
            p.t_end_s += t_first_s;
            self.acc.add_position(p.clone())?;
            sh.recorded.push(p);
        }
        Ok(())
    }
}

impl LiveSide for Stage1Side {
    type Error = Stage1Error;

    fn take(&mut self, batch: &[Sample]) -> Result<bool, Stage1Error> {
        let Some(first) = batch.first() else { return Ok(false) };
        let t_first = *self.t_first_s.get_or_insert(first.t_us as f64 * 1e-6);
        self.take_pending(t_first)?;
        for s in batch {
            self.acc.push(s);
        }
        Ok(true)
    }

    fn is_still(&self) -> bool {
        self.acc.is_still()
    }

    fn after_batch(&mut self, t_s: f64) -> Result<(), Stage1Error> {
        let Some(t_first) = self.t_first_s else { return Ok(()) };
        let now = t_first + t_s;
        let (acc, judged) = (&self.acc, &mut self.judged);
        let mut sh = None;
        while *judged < acc.positions().len() && acc.positions()[*judged].t_end_s + VERDICT_MARGIN_S < now {
            let m = acc.measurement(*judged);
            if let Some(why) = &m.disturbed {
                tracing::warn!(position = %m.label, "{why}");
            }
            sh.get_or_insert_with(|| self.shared.lock().unwrap_or_else(|e| e.into_inner()))
                .verdicts
                .insert(m.label.clone(), m.disturbed);
            *judged += 1;
        }
        Ok(())
    }
}

/// Stage 1's engine thread: [`Stage1Side`] fed until the sample loop closes.
pub(super) fn stage1_thread(
    cfg: &Config,
    rx: mpsc::Receiver<ToEngine>,
    state_tx: watch::Sender<ImuState>,
    processed: Arc<AtomicU64>,
    shared: Stage1Shared,
) -> Result<(), Stage1Error> {
    let acc = crate::stage1::Stage1Accumulator::live(cfg)?;
    let mut side = Stage1Side { acc, shared, t_first_s: None, judged: 0 };
    feed(&mut side, rx, &state_tx, &processed)?;
    // A position started just before the end is still recorded.
    if let Some(t) = side.t_first_s {
        side.take_pending(t)?;
    }
    Ok(())
}

/// Stage 2's live side: the engine, its events forwarded to the hub.
struct EngineSide<'a> {
    engine: Engine,
    events: Vec<Event>,
    hub: &'a Hub,
    run_id: i64,
    last_estimate: Option<Instant>,
}

impl EngineSide<'_> {
    fn forward_events(&mut self) {
        for e in self.events.drain(..) {
            forward_event(self.hub, self.run_id, e, &mut self.last_estimate);
        }
    }
}

impl LiveSide for EngineSide<'_> {
    type Error = std::convert::Infallible;

    fn take(&mut self, batch: &[Sample]) -> Result<bool, Self::Error> {
        for s in batch {
            self.engine.push(s, &mut self.events);
        }
        Ok(true)
    }

    fn is_still(&self) -> bool {
        self.engine.is_still()
    }

    fn after_batch(&mut self, _t_s: f64) -> Result<(), Self::Error> {
        self.forward_events();
        Ok(())
    }
}

/// The engine's own thread: samples in, state and events out.
pub(super) fn engine_thread(
    cfg: &Config,
    stage1: Option<&crate::result::AccelStage1Result>,
    rx: mpsc::Receiver<ToEngine>,
    state_tx: watch::Sender<ImuState>,
    hub: Arc<Hub>,
    run_id: i64,
    processed: Arc<AtomicU64>,
) -> Result<CalibrationResult, crate::engine::EngineError> {
    let engine = Engine::new(&cfg.engine(), stage1)?;
    let mut side = EngineSide { engine, events: Vec::new(), hub: &hub, run_id, last_estimate: None };
    let Ok(()) = feed(&mut side, rx, &state_tx, &processed);
    let EngineSide { engine, mut events, hub, run_id, mut last_estimate } = side;
    let r = engine.finish(&mut events);
    for e in events.drain(..) {
        forward_event(hub, run_id, e, &mut last_estimate);
    }
    r
}

fn forward_event(hub: &Hub, run_id: i64, e: Event, last_estimate: &mut Option<Instant>) {
    match e {
        Event::Estimate { t_s, estimate } => {
            // Watchers want a live view, not every estimate of a 50x run.
            let now = Instant::now();
            if last_estimate.is_none_or(|t| now.duration_since(t) >= Duration::from_millis(500)) {
                *last_estimate = Some(now);
                hub.publish(Message::Estimate(Estimate { run: run_id, t_s, estimate: estimate.into() }));
            }
        }
        Event::Warning { t_s, message } => {
            tracing::warn!(t_s, "engine: {message}");
        }
        Event::Aligned { t_s, roll_deg, pitch_deg, yaw_deg, .. } => {
            tracing::info!(t_s, roll_deg, pitch_deg, yaw_deg, "aligned");
        }
        Event::StepBoundary { t_s, index } => tracing::info!(t_s, index, "engine: step boundary in the data"),
        Event::Stillness { .. } | Event::Progress { .. } => {}
    }
}
