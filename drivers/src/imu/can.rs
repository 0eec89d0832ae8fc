//! The IMU over CAN, live: transports ([`CanTransport`]) only receive
//! frames (in memory, from a candump log, or from a SocketCAN socket), and
//! [`CanSource`] is the live source: it opens a transport, reopens it with
//! backoff when it fails, and reports like the serial source
//! ([`SourceEvent`]). The frame codec is `can_frame.rs`, re-exported here.

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

pub use super::can_frame::{
    carries_time, encode_can_sample, CanAssembler, CanCounters, CanEncodeError, CanSampleFrames, RxFrame,
};
use super::capture::{format_candump, CandumpReader, CaptureError};
use super::frame::DecodeCounters;
use super::sample::Sample;
use super::source::{run_reconnecting, send_all, Reconnecting, SourceBuilder, SourceEvent, SourceOptions, SourceStats};

// ---------------------------------------------------------------------------
// Transports.

#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("CAN interface {interface}: {message}; check `ip link show {interface}` (up, bitrate 1000000) and interface.can.interface in station.toml")]
    Open { interface: String, message: String },
    #[error("CAN interface {interface}: {message}")]
    Read { interface: String, message: String },
    #[error(transparent)]
    Capture(#[from] CaptureError),
}

/// Where CAN frames come from.
pub trait CanTransport: Send {
    /// The next frame; `None` when the source has ended.
    fn recv(&mut self) -> impl Future<Output = Result<Option<RxFrame>, CanError>> + Send;
}

/// Frames from memory (tests).
#[derive(Debug, Clone, Default)]
pub struct MemoryTransport {
    frames: VecDeque<RxFrame>,
}

impl MemoryTransport {
    pub fn new(frames: impl IntoIterator<Item = RxFrame>) -> Self {
        Self { frames: frames.into_iter().collect() }
    }
}

impl CanTransport for MemoryTransport {
    async fn recv(&mut self) -> Result<Option<RxFrame>, CanError> {
        Ok(self.frames.pop_front())
    }
}

/// Frames from a channel (a live feed in tests, or a bridge).
pub struct ChannelTransport(pub mpsc::Receiver<RxFrame>);

impl CanTransport for ChannelTransport {
    async fn recv(&mut self) -> Result<Option<RxFrame>, CanError> {
        Ok(self.0.recv().await)
    }
}

/// Frames from a candump log (replay).
pub struct CandumpTransport {
    reader: CandumpReader,
}

impl CandumpTransport {
    pub fn open(path: impl Into<PathBuf>) -> Result<Self, CanError> {
        Ok(Self { reader: CandumpReader::open(path)? })
    }

    pub fn reader(&self) -> &CandumpReader {
        &self.reader
    }
}

impl CanTransport for CandumpTransport {
    async fn recv(&mut self) -> Result<Option<RxFrame>, CanError> {
        Ok(self.reader.next_frame()?)
    }
}

/// A live SocketCAN interface (`can0`, `vcan0`), through socketcan's tokio
/// socket. Receive times are the kernel's (`SO_TIMESTAMPNS`: when the frame
/// reached the socket, wall clock, in microseconds), not the time this task
/// got round to reading it: a reader held up for a while reads a burst of
/// frames whose times still show the bus's spacing, which is what the
/// assembler's gap-versus-wrap decision needs (`can_frame.rs`).
pub struct SocketCanTransport {
    interface: String,
    sock: socketcan::tokio::CanSocket,
    /// Frames that came without a kernel time (read time used instead).
    untimed: u64,
}

impl SocketCanTransport {
    /// Open `interface` with kernel receive timestamps on; needs a tokio runtime.
    pub fn open(interface: &str) -> Result<Self, CanError> {
        use socketcan::SocketOptions;
        let err = |e: std::io::Error| CanError::Open { interface: interface.to_string(), message: e.to_string() };
        let sock = socketcan::tokio::CanSocket::open(interface).map_err(err)?;
        sock.set_recv_timestamp(true).map_err(err)?;
        Ok(Self { interface: interface.to_string(), sock, untimed: 0 })
    }

    /// Frames so far that carried no kernel receive time.
    pub fn untimed_frames(&self) -> u64 {
        self.untimed
    }
}

/// A receive time in microseconds since the epoch: the kernel's when it
/// gave one, else `read_time` (the clock now).
pub fn rx_time_us(kernel: Option<std::time::SystemTime>, read_time: impl FnOnce() -> std::time::SystemTime) -> i64 {
    let t = kernel.unwrap_or_else(read_time);
    t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| i64::try_from(d.as_micros()).unwrap_or(i64::MAX))
}

impl CanTransport for SocketCanTransport {
    async fn recv(&mut self) -> Result<Option<RxFrame>, CanError> {
        use socketcan::{EmbeddedFrame, Frame};
        loop {
            let read = self.sock.read_frame_with_timestamps().await;
            let (frame, stamps) =
                read.map_err(|e| CanError::Read { interface: self.interface.clone(), message: e.to_string() })?;
            let socketcan::CanFrame::Data(d) = frame else {
                // Remote and error frames carry no IMU data.
                continue;
            };
            if stamps.socket.is_none() {
                self.untimed += 1;
                if self.untimed == 1 {
                    tracing::warn!(
                        interface = %self.interface,
                        "CAN frames arrive without a kernel receive time (SO_TIMESTAMPNS): using the read time, \
                         so a long pause of this reader can be taken for a gap"
                    );
                }
            }
            let payload = d.data();
            let mut data = [0u8; 8];
            let len = payload.len().min(8);
            data[..len].copy_from_slice(&payload[..len]);
            return Ok(Some(RxFrame {
                rx_time_us: rx_time_us(stamps.socket, std::time::SystemTime::now),
                id: d.raw_id(),
                extended: d.is_extended(),
                len: len as u8,
                data,
            }));
        }
    }
}

/// A CAN source running over the transports `open` makes; the assembler
/// is kept across reopenings, so that an outage shows as a `seq` gap.
struct CanRun<T, O> {
    source: CanSource,
    open: O,
    transport: std::marker::PhantomData<fn() -> T>,
}

impl<T: CanTransport, O: FnMut() -> Result<T, CanError> + Send> Reconnecting for CanRun<T, O> {
    type Conn = T;
    type Error = CanError;
    const RETRYING: &'static str = "reopening";

    fn device(&self) -> String {
        self.source.interface.clone()
    }

    fn options(&self) -> &SourceOptions {
        &self.source.opts
    }

    fn open(&mut self) -> Result<T, CanError> {
        (self.open)()
    }

    async fn read(
        &mut self,
        mut transport: T,
        stats: &mut SourceStats,
        tick: &mut tokio::time::Interval,
        samples: &mpsc::Sender<Sample>,
        cancel: &CancellationToken,
        emit: &impl Fn(SourceEvent),
    ) -> Option<String> {
        match self.source.pump(&mut transport, samples, cancel, tick, stats, emit).await {
            Pump::Stopped => None,
            Pump::Ended => Some(format!(
                "CAN interface {}: the transport ended (interface down or adapter unplugged)",
                self.source.interface
            )),
            Pump::Failed(e) => Some(e.to_string()),
        }
    }

    fn lost(&mut self) -> Vec<Sample> {
        // The assembler holds its partial sample over the outage.
        Vec::new()
    }

    fn finish(
        &mut self,
        samples: &mpsc::Sender<Sample>,
        stats: &SourceStats,
        emit: &impl Fn(SourceEvent),
    ) -> SourceStats {
        self.source.finish(samples, stats, emit)
    }
}

/// How one transport's reading ended.
enum Pump {
    /// Cancelled, or the sample receiver went away.
    Stopped,
    Ended,
    Failed(CanError),
}

/// The live CAN IMU source: like [`super::serial::SerialSource`], it runs on
/// a task until cancelled, tees every frame (as a candump line) to the raw
/// capture, and when the interface fails (bus-off, the adapter unplugged,
/// the interface taken down) reports it and reopens with backoff, keeping
/// the assembler so that the outage shows as a `seq` gap.
pub struct CanSource {
    interface: String,
    assembler: CanAssembler,
    opts: SourceOptions,
}

impl SourceBuilder for CanSource {
    fn options(&mut self) -> &mut SourceOptions {
        &mut self.opts
    }
}

impl CanSource {
    pub fn new(interface: impl Into<String>, id_base: u16, sample_rate_hz: f64) -> Self {
        Self {
            interface: interface.into(),
            assembler: CanAssembler::new(id_base, sample_rate_hz),
            opts: SourceOptions::default(),
        }
    }

    /// Read the SocketCAN interface until `cancel` or the sample receiver
    /// goes away. Needs a tokio runtime.
    pub async fn run(
        self,
        samples: mpsc::Sender<Sample>,
        events: mpsc::Sender<SourceEvent>,
        cancel: CancellationToken,
    ) -> Result<SourceStats, CanError> {
        let interface = self.interface.clone();
        self.run_with(move || SocketCanTransport::open(&interface), samples, events, cancel).await
    }

    /// [`CanSource::run`] over the transports `open` makes: each call is a
    /// (re)connection. A transport that errors or ends is a lost interface.
    /// Errors only when the first open fails under [`FirstOpen::FailFast`].
    pub async fn run_with<T: CanTransport, O: FnMut() -> Result<T, CanError> + Send>(
        self,
        open: O,
        samples: mpsc::Sender<Sample>,
        events: mpsc::Sender<SourceEvent>,
        cancel: CancellationToken,
    ) -> Result<SourceStats, CanError> {
        let run = CanRun { source: self, open, transport: std::marker::PhantomData };
        run_reconnecting(run, samples, events, cancel).await
    }

    /// Read one finite transport (a candump log, frames in memory) to its
    /// end, `cancel`, or until the sample receiver goes away; no reopening.
    pub async fn run_transport<T: CanTransport>(
        mut self,
        mut transport: T,
        samples: mpsc::Sender<Sample>,
        cancel: CancellationToken,
    ) -> Result<SourceStats, CanError> {
        let mut tick = tokio::time::interval(Duration::from_secs(3600));
        tick.tick().await;
        let stats = SourceStats { connects: 1, ..SourceStats::default() };
        let none = |_: SourceEvent| {};
        if let Pump::Failed(e) = self.pump(&mut transport, &samples, &cancel, &mut tick, &stats, &none).await {
            return Err(e);
        }
        Ok(self.finish(&samples, &stats, &none))
    }

    /// Frames to samples until the transport ends or fails, `cancel`, or
    /// the receiver goes away; counters every `tick`.
    async fn pump<T: CanTransport>(
        &mut self,
        transport: &mut T,
        samples: &mpsc::Sender<Sample>,
        cancel: &CancellationToken,
        tick: &mut tokio::time::Interval,
        stats: &SourceStats,
        emit: &impl Fn(SourceEvent),
    ) -> Pump {
        let mut line = String::with_capacity(64);
        let mut batch = Vec::with_capacity(8);
        loop {
            tokio::select! {
                biased;
                _ = cancel.cancelled() => return Pump::Stopped,
                _ = tick.tick() => emit(SourceEvent::Stats(self.stats(stats))),
                f = transport.recv() => match f {
                    Ok(Some(frame)) => {
                        self.tee(&frame, &mut line, emit);
                        self.assembler.push(&frame, &mut |s| batch.push(s));
                        if !send_all(samples, std::mem::take(&mut batch), cancel).await {
                            return Pump::Stopped;
                        }
                    }
                    Ok(None) => return Pump::Ended,
                    Err(e) => return Pump::Failed(e),
                }
            }
        }
    }

    /// The held samples out (best effort: the receiver may be gone at
    /// shutdown) and the final counters, also as a last `Stats` event.
    fn finish(&mut self, samples: &mpsc::Sender<Sample>, s: &SourceStats, emit: &impl Fn(SourceEvent)) -> SourceStats {
        let mut batch = Vec::new();
        self.assembler.finish(&mut |s| batch.push(s));
        for x in batch {
            if samples.try_send(x).is_err() {
                break;
            }
        }
        let stats = self.stats(s);
        emit(SourceEvent::Stats(stats));
        stats
    }

    fn stats(&self, s: &SourceStats) -> SourceStats {
        let c = self.assembler.counters();
        SourceStats {
            decode: DecodeCounters { frames: c.frames, lost_samples: c.lost_samples, ..DecodeCounters::default() },
            can: Some(c),
            ..*s
        }
    }

    fn tee(&mut self, frame: &RxFrame, line: &mut String, emit: &impl Fn(SourceEvent)) {
        line.clear();
        format_candump(frame, &self.interface, line);
        self.opts.tee(line.as_bytes(), emit);
    }
}

#[cfg(test)]
mod tests {
    use super::rx_time_us;
    use std::time::{Duration, SystemTime, UNIX_EPOCH};

    #[test]
    fn the_kernel_receive_time_wins_over_the_read_time() {
        let kernel = UNIX_EPOCH + Duration::new(1_785_099_856, 242_430_123);
        let read = || UNIX_EPOCH + Duration::new(1_785_099_857, 0);
        assert_eq!(rx_time_us(Some(kernel), read), 1_785_099_856_242_430);
        assert_eq!(rx_time_us(None, read), 1_785_099_857_000_000, "no kernel time: the read time");
        // A clock before the epoch gives 0, never a panic.
        assert_eq!(rx_time_us(None, || UNIX_EPOCH - Duration::from_secs(5)), 0);
        assert!(rx_time_us(None, SystemTime::now) > 1_700_000_000_000_000);
    }
}
