//! What the serial and the CAN source share: the events they report, their
//! counters, the builder options (raw tee, reconnect backoff, stats cadence,
//! what a failed first open does) and the reconnect loop
//! ([`run_reconnecting`]) over what each source does differently
//! ([`Reconnecting`]). The sources themselves are `serial.rs` and `can.rs`.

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

/// What the reconnect loop ([`run_reconnecting`]) needs of a source: how
/// to open its device, read one connection, and stop.
pub(crate) trait Reconnecting {
    /// An open device: the port, the CAN transport.
    type Conn;
    type Error: std::fmt::Display;
    /// What the log says the source does after a loss.
    const RETRYING: &'static str;

    /// The device's name in events and logs.
    fn device(&self) -> String;
    fn options(&self) -> &SourceOptions;
    fn open(&mut self) -> Result<Self::Conn, Self::Error>;
    /// Read one connection until it is lost (the reason) or stopped
    /// (`None`: cancelled, or the sample receiver went away).
    async fn read(
        &mut self,
        conn: Self::Conn,
        stats: &mut SourceStats,
        tick: &mut tokio::time::Interval,
        samples: &mpsc::Sender<Sample>,
        cancel: &CancellationToken,
        emit: &impl Fn(SourceEvent),
    ) -> Option<String>;
    /// The connection was lost: the samples it completed at its end.
    fn lost(&mut self) -> Vec<Sample>;
    /// The source stops: what it holds sent on (best effort: the receiver
    /// may be gone at shutdown), and the final counters, also as a last
    /// `Stats` event.
    fn finish(
        &mut self,
        samples: &mpsc::Sender<Sample>,
        stats: &SourceStats,
        emit: &impl Fn(SourceEvent),
    ) -> SourceStats;
}

/// The loop of both sources: open the device, read it until it is lost,
/// say so, wait out the backoff and open it again (a failed open retried
/// with a growing backoff), until `cancel` or until the sample receiver
/// goes away. Returns the final counters (also sent as a last `Stats`
/// event). Errors only when the first open fails under [`FirstOpen::FailFast`].
pub(crate) async fn run_reconnecting<S: Reconnecting>(
    mut source: S,
    samples: mpsc::Sender<Sample>,
    events: mpsc::Sender<SourceEvent>,
    cancel: CancellationToken,
) -> Result<SourceStats, S::Error> {
    let dev = source.device();
    let mut stats = SourceStats::default();
    let mut backoff = source.options().backoff_initial();
    let mut failed_attempts = 0u32;
    let mut lost_at: Option<Instant> = None;
    let mut stats_tick = tokio::time::interval(source.options().stats_interval());
    stats_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let emit = |e: SourceEvent| {
        // Status events must never stall acquisition: drop one when full.
        if let Err(mpsc::error::TrySendError::Full(e)) = events.try_send(e) {
            tracing::debug!(?e, "source event channel full, event dropped");
        }
    };
    loop {
        if cancel.is_cancelled() {
            break;
        }
        let conn = match source.open() {
            Ok(c) => c,
            Err(e) => {
                if source.options().fails_fast(&stats) {
                    return Err(e);
                }
                failed_attempts += 1;
                let max = source.options().backoff_max();
                if !retry_after(&dev, e.to_string(), &mut backoff, max, &emit, &cancel).await {
                    break;
                }
                continue;
            }
        };
        report_connected(&mut stats, &dev, failed_attempts, lost_at, &emit);
        failed_attempts = 0;
        backoff = source.options().backoff_initial();
        let read = source.read(conn, &mut stats, &mut stats_tick, &samples, &cancel, &emit).await;
        let Some(reason) = read else { break };
        let tail = source.lost();
        stats.connected = false;
        lost_at = Some(Instant::now());
        tracing::warn!("{reason}; {}", S::RETRYING);
        emit(SourceEvent::Lost { device: dev.clone(), reason });
        if !send_all(&samples, tail, &cancel).await {
            break;
        }
        tokio::select! {
            _ = cancel.cancelled() => break,
            _ = tokio::time::sleep(backoff) => {}
        }
    }
    stats.connected = false;
    Ok(source.finish(&samples, &stats, &emit))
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
