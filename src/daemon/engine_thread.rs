//! The live side of a run on its own thread: the engine (stage 2), the
//! stage-1 accumulator (stage 1), each fed [`ToEngine`] messages by the
//! sample loop, telling the executor what the data shows ([`ImuState`]).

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

/// Stage 1's engine thread: the stage-1 accumulator (stillness with the
/// gyros off, the per-position averages) over the live samples; positions
/// from the executor in, verdicts out.
pub(super) fn stage1_thread(
    cfg: &Config,
    mut rx: mpsc::Receiver<ToEngine>,
    state_tx: watch::Sender<ImuState>,
    processed: Arc<AtomicU64>,
    shared: Stage1Shared,
) -> Result<(), String> {
    let mut acc = crate::stage1::Stage1Accumulator::live(cfg).map_err(|e| e.to_string())?;
    let mut st = ImuState { connected: true, last_motion_t_s: -1.0, ..Default::default() };
    let mut clock = ImuClock::default();
    // The accumulator's (the recording's) time of run time 0: the first sample's clock.
    let mut t_first_s: Option<f64> = None;
    let mut judged = 0;
    let take_pending = |acc: &mut crate::stage1::Stage1Accumulator, t_first_s: f64| -> Result<(), String> {
        let mut sh = shared.lock().unwrap_or_else(|e| e.into_inner());
        for mut p in std::mem::take(&mut sh.pending) {
            p.t_start_s += t_first_s;
            p.t_end_s += t_first_s;
            acc.add_position(p.clone()).map_err(|e| e.to_string())?;
            sh.recorded.push(p);
        }
        Ok(())
    };
    while let Some(msg) = rx.blocking_recv() {
        match msg {
            ToEngine::Samples(batch) => {
                let Some(first) = batch.first() else { continue };
                let t_first = *t_first_s.get_or_insert(first.t_us as f64 * 1e-6);
                // Positions started since the last batch, before their data.
                take_pending(&mut acc, t_first)?;
                for s in &batch {
                    acc.push(s);
                }
                note_batch(&mut st, &mut clock, &batch, acc.is_still(), &processed);
                let now = t_first + st.t_s;
                let mut sh = None;
                while judged < acc.positions().len() && acc.positions()[judged].t_end_s + VERDICT_MARGIN_S < now {
                    let m = acc.measurement(judged);
                    if let Some(why) = &m.disturbed {
                        tracing::warn!(position = %m.label, "{why}");
                    }
                    sh.get_or_insert_with(|| shared.lock().unwrap_or_else(|e| e.into_inner()))
                        .verdicts
                        .insert(m.label.clone(), m.disturbed);
                    judged += 1;
                }
            }
            other => {
                if !note_source(&mut st, &state_tx, other) {
                    continue;
                }
            }
        }
        state_tx.send_replace(st.clone());
    }
    // A position started just before the end is still recorded.
    if let Some(t) = t_first_s {
        take_pending(&mut acc, t)?;
    }
    Ok(())
}

/// The engine's own thread: samples in, state and events out.
pub(super) fn engine_thread(
    cfg: &Config,
    stage1: Option<&crate::result::AccelStage1Result>,
    mut rx: mpsc::Receiver<ToEngine>,
    state_tx: watch::Sender<ImuState>,
    hub: Arc<Hub>,
    run_id: i64,
    processed: Arc<AtomicU64>,
) -> Result<CalibrationResult, crate::engine::EngineError> {
    let mut engine = Engine::new(&cfg.engine(), stage1)?;
    let mut events = Vec::new();
    let mut st = ImuState { connected: true, last_motion_t_s: -1.0, ..Default::default() };
    let mut clock = ImuClock::default();
    let mut last_estimate: Option<Instant> = None;
    while let Some(msg) = rx.blocking_recv() {
        match msg {
            ToEngine::Samples(batch) => {
                for s in &batch {
                    engine.push(s, &mut events);
                }
                note_batch(&mut st, &mut clock, &batch, engine.is_still(), &processed);
                for e in events.drain(..) {
                    forward_event(&hub, run_id, e, &mut last_estimate);
                }
            }
            other => {
                if !note_source(&mut st, &state_tx, other) {
                    continue;
                }
            }
        }
        state_tx.send_replace(st.clone());
    }
    let r = engine.finish(&mut events);
    for e in events.drain(..) {
        forward_event(&hub, run_id, e, &mut last_estimate);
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
                hub.publish(Message::Estimate(Estimate { run: run_id, t_s, estimate }));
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
