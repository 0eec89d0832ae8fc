//! From the IMU source to the engine thread: the sample loop batches the
//! source's samples, passes its events on as [`ToEngine`] messages, flushes
//! the raw capture and feeds the watchdog while the pipeline moves.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::mpsc;

use station_drivers::imu::capture::CaptureWriter;
use station_drivers::imu::serial::SourceEvent;
use station_drivers::imu::Sample;

use crate::control::{Hub, Message};

use super::notify::Notifier;

/// Samples per batch handed to the engine thread, and batches in flight:
/// about 2 s of data at 2000 Hz before the source is held back.
pub(super) const BATCH: usize = 1024;
const BATCH_AGE: Duration = Duration::from_millis(40);
pub(super) const ENGINE_QUEUE: usize = 4;

pub(super) enum ToEngine {
    Samples(Vec<Sample>),
    Link {
        connected: bool,
    },
    /// The source's counters: lost samples, and bytes read (with no valid
    /// frame in them, the baud rate is wrong).
    Stats {
        lost_samples: u64,
        bytes: u64,
    },
    /// The raw capture cannot be written: the run must stop.
    CaptureFailed(String),
}

/// Unwraps the 32-bit microsecond IMU clock into seconds since the first sample.
#[derive(Default)]
pub(super) struct ImuClock {
    last: Option<u32>,
    t_us: u64,
}

impl ImuClock {
    pub(super) fn push(&mut self, t_us: u32) -> f64 {
        if let Some(last) = self.last {
            self.t_us += t_us.wrapping_sub(last) as u64;
        }
        self.last = Some(t_us);
        self.t_us as f64 * 1e-6
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) async fn sample_loop(
    mut samples: mpsc::Receiver<Sample>,
    mut events: mpsc::Receiver<SourceEvent>,
    engine: mpsc::Sender<ToEngine>,
    capture: Arc<Mutex<CaptureWriter>>,
    flush_every: Duration,
    notifier: Arc<Notifier>,
    hub: Arc<Hub>,
    processed: Arc<AtomicU64>,
    received: Arc<AtomicU64>,
) {
    let mut flush = tokio::time::interval(flush_every);
    flush.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut watchdog = tokio::time::interval(notifier.watchdog_interval().map_or(Duration::from_secs(1), |d| d / 2));
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut buf = Vec::with_capacity(BATCH);
    let mut last_processed = 0;
    let mut link_up = true;
    let mut events_open = true;
    // Samples go to the engine in batches of up to BATCH, or once BATCH_AGE
    // old when the next read arrives: at 2000 Hz real time a wakeup of the
    // engine (and of the executor after it) per 80 to 120 samples, on the
    // source's wake-ups, none of the loop's own. The deadline (twice the
    // age) only fires when the data stops.
    let mut first_at: Option<tokio::time::Instant> = None;
    loop {
        let room = BATCH - buf.len();
        let due = async {
            match first_at {
                Some(t) => tokio::time::sleep_until(t + 2 * BATCH_AGE).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            n = samples.recv_many(&mut buf, room), if room > 0 => {
                if n == 0 {
                    break;
                }
                received.fetch_add(n as u64, Ordering::Relaxed);
                let now = tokio::time::Instant::now();
                let first = *first_at.get_or_insert(now);
                if buf.len() >= BATCH || now - first >= BATCH_AGE {
                    first_at = None;
                    let batch = std::mem::replace(&mut buf, Vec::with_capacity(BATCH));
                    if engine.send(ToEngine::Samples(batch)).await.is_err() {
                        break;
                    }
                }
            }
            _ = due => {
                first_at = None;
                let batch = std::mem::replace(&mut buf, Vec::with_capacity(BATCH));
                if engine.send(ToEngine::Samples(batch)).await.is_err() {
                    break;
                }
            }
            ev = events.recv(), if events_open => match ev {
                None => events_open = false,
                Some(SourceEvent::Lost { device, reason }) => {
                    link_up = false;
                    hub.publish(Message::warning(format!("IMU lost on {device}: {reason}; waiting for it to come back")));
                    let _ = engine.send(ToEngine::Link { connected: false }).await;
                }
                Some(SourceEvent::Reconnected { device, outage_s, .. }) => {
                    link_up = true;
                    hub.publish(Message::warning(format!("IMU back on {device} after {outage_s:.1} s; the run continues at the next dwell")));
                    let _ = engine.send(ToEngine::Link { connected: true }).await;
                }
                Some(SourceEvent::CaptureFailed { reason }) => {
                    hub.publish(Message::error(format!("raw capture stopped: {reason}; the run stops")));
                    let _ = engine.send(ToEngine::CaptureFailed(reason)).await;
                }
                Some(SourceEvent::Stats(s)) => {
                    let _ = engine.send(ToEngine::Stats { lost_samples: s.decode.lost_samples, bytes: s.bytes }).await;
                }
                Some(_) => {}
            },
            _ = flush.tick() => {
                let flushed = capture.lock().unwrap_or_else(|e| e.into_inner()).flush();
                if let Err(e) = flushed {
                    tracing::error!("capture flush: {e}");
                    let _ = engine.send(ToEngine::CaptureFailed(e.to_string())).await;
                }
            }
            _ = watchdog.tick() => {
                // Only a pipeline that moves (or waits for a lost device) is alive.
                let now = processed.load(Ordering::Relaxed);
                if now != last_processed || !link_up {
                    notifier.watchdog();
                }
                last_processed = now;
            }
        }
    }
    if !buf.is_empty() {
        let _ = engine.send(ToEngine::Samples(buf)).await;
    }
    if let Err(e) = capture.lock().unwrap_or_else(|e| e.into_inner()).flush() {
        tracing::error!("capture flush: {e}");
    }
}
