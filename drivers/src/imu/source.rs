//! What the serial and the CAN source share: the events they report, their
//! counters, the builder options (raw tee, reconnect backoff, stats cadence,
//! what a failed first open does) and the reconnect helpers. The sources
//! themselves are `serial.rs` and `can.rs`.

use std::time::Duration;

use serde::Serialize;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::can_frame::CanCounters;
use super::capture::RawSink;
use super::frame::DecodeCounters;
use super::sample::Sample;

/// What the source tells the daemon.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum SourceEvent {
    /// First connection.
    Connected { device: String },
    /// The device went away or errored; the source retries with backoff.
    Lost { device: String, reason: String },
    /// Connected again after a loss (or after failed opens).
    Reconnected { device: String, attempts: u32, outage_s: f64 },
    /// An open attempt failed; the next one is in `retry_in_s`.
    OpenFailed { device: String, reason: String, retry_in_s: f64 },
    /// Writing the raw capture failed; the source keeps reading but stops teeing.
    CaptureFailed { reason: String },
    /// Periodic and final counters.
    Stats(SourceStats),
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SourceStats {
    /// The frame counters (for a CAN source: complete samples as `frames`
    /// and its `lost_samples`; the full docs/icd.md section 2 counters are in `can`).
    pub decode: DecodeCounters,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub can: Option<CanCounters>,
    pub bytes: u64,
    pub connects: u64,
    pub reconnects: u64,
    pub connected: bool,
}

/// What to do when the very first open fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FirstOpen {
    /// Return the error from `run` (a misconfigured device is reported at once).
    FailFast,
    /// Retry with backoff like a reconnect (the adapter may be plugged in later).
    Retry,
}

/// What the serial and the CAN source share: the raw tee, the reconnect
/// backoff, the stats cadence and what a failed first open does.
pub struct SourceOptions {
    sink: Option<Box<dyn RawSink>>,
    backoff_initial: Duration,
    backoff_max: Duration,
    stats_interval: Duration,
    first_open: FirstOpen,
}

impl Default for SourceOptions {
    fn default() -> Self {
        Self {
            sink: None,
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            stats_interval: Duration::from_secs(1),
            first_open: FirstOpen::FailFast,
        }
    }
}

impl SourceOptions {
    pub(crate) fn backoff_initial(&self) -> Duration {
        self.backoff_initial
    }

    pub(crate) fn stats_interval(&self) -> Duration {
        self.stats_interval
    }

    /// Whether a failed open ends `run` (the very first, under `FailFast`).
    pub(crate) fn fails_fast(&self, stats: &SourceStats) -> bool {
        stats.connects == 0 && self.first_open == FirstOpen::FailFast
    }

    pub(crate) fn backoff_max(&self) -> Duration {
        self.backoff_max
    }

    /// Tee `raw` to the capture; a write error stops the tee, said once.
    pub(crate) fn tee(&mut self, raw: &[u8], emit: &impl Fn(SourceEvent)) {
        if let Some(sink) = self.sink.as_mut() {
            if let Err(e) = sink.write_raw(raw) {
                tracing::error!("raw capture stopped: {e}");
                emit(SourceEvent::CaptureFailed { reason: e.to_string() });
                self.sink = None;
            }
        }
    }
}

/// An open failed: say so, wait out the backoff (doubling it, up to
/// `backoff_max`, for the next time). False when cancelled meanwhile.
pub(crate) async fn retry_after(
    dev: &str,
    reason: String,
    backoff: &mut Duration,
    backoff_max: Duration,
    emit: &impl Fn(SourceEvent),
    cancel: &CancellationToken,
) -> bool {
    tracing::warn!("{reason}; retrying in {:.1} s", backoff.as_secs_f64());
    emit(SourceEvent::OpenFailed { device: dev.to_string(), reason, retry_in_s: backoff.as_secs_f64() });
    let cancelled = tokio::select! {
        _ = cancel.cancelled() => true,
        _ = tokio::time::sleep(*backoff) => false,
    };
    *backoff = (*backoff * 2).min(backoff_max);
    !cancelled
}

/// A (re)connection: count it and say which it was.
pub(crate) fn report_connected(
    stats: &mut SourceStats,
    dev: &str,
    failed_attempts: u32,
    lost_at: Option<Instant>,
    emit: &impl Fn(SourceEvent),
) {
    stats.connects += 1;
    stats.connected = true;
    if stats.connects == 1 {
        tracing::info!("IMU source {dev} connected");
        emit(SourceEvent::Connected { device: dev.to_string() });
    } else {
        stats.reconnects += 1;
        let outage_s = lost_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
        tracing::info!("IMU source {dev} back after {outage_s:.2} s ({failed_attempts} failed attempts)");
        emit(SourceEvent::Reconnected { device: dev.to_string(), attempts: failed_attempts, outage_s });
    }
}

/// The builder options of both IMU sources.
pub trait SourceBuilder: Sized {
    fn options(&mut self) -> &mut SourceOptions;

    /// Tee every raw byte (serial) or frame as a candump line (CAN) to
    /// `sink` (the capture writer).
    fn with_raw_sink(mut self, sink: Box<dyn RawSink>) -> Self {
        self.options().sink = Some(sink);
        self
    }

    /// Reconnect delays: `initial`, doubling up to `max`.
    fn with_backoff(mut self, initial: Duration, max: Duration) -> Self {
        let o = self.options();
        o.backoff_initial = initial;
        o.backoff_max = max.max(initial);
        self
    }

    fn with_stats_interval(mut self, every: Duration) -> Self {
        self.options().stats_interval = every.max(Duration::from_millis(10));
        self
    }

    fn with_first_open(mut self, first_open: FirstOpen) -> Self {
        self.options().first_open = first_open;
        self
    }
}

/// Send in order; false when the receiver is gone or on cancellation.
pub(crate) async fn send_all(tx: &mpsc::Sender<Sample>, samples: Vec<Sample>, cancel: &CancellationToken) -> bool {
    for s in samples {
        match tx.try_send(s) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Closed(_)) => return false,
            Err(mpsc::error::TrySendError::Full(s)) => {
                tokio::select! {
                    _ = cancel.cancelled() => return false,
                    r = tx.send(s) => if r.is_err() { return false },
                }
            }
        }
    }
    true
}
