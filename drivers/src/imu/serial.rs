//! The IMU on a serial port (RS-422 adapter, docs/icd.md section 1).
//!
//! [`SerialSource`] opens the device, reads it in batches (when the port
//! has nothing more it fills for [`READ_COALESCE`] before the next read, so
//! the station wakes per batch, not per frame), frames the bytes with
//! [`FrameCodec`] (a `tokio_util` codec on [`FrameDecoder`]), sends every
//! sample on a channel, tees the raw bytes to an optional [`RawSink`](super::capture::RawSink) (the
//! capture), reports [`SourceEvent`]s, and reconnects with backoff when the
//! device vanishes or errors, until cancelled.
//!
//! A pty master that closes looks like an unplugged adapter: the slave
//! reads end-of-file, unread input is discarded, and the `/dev/pts/N` node
//! disappears at once (measured; see the pty tests).

use std::io;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

use bytes::{Bytes, BytesMut};
use tokio::sync::mpsc;
use tokio_util::codec::Decoder;
use tokio_util::sync::CancellationToken;

use super::frame::{DecodeCounters, FrameDecoder};
use super::sample::Sample;
use super::source::{run_reconnecting, send_all, Reconnecting};
pub use super::source::{FirstOpen, SourceBuilder, SourceEvent, SourceOptions, SourceStats};

/// Why the port could not be used, worded to say what to do.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    #[error("serial device {device}: no such device; check the cable and adapter, and interface.serial.device in station.toml")]
    NotFound { device: PathBuf },
    #[error("serial device {device}: permission denied; add the user to group dialout (sudo usermod -aG dialout $USER, then log in again)")]
    PermissionDenied { device: PathBuf },
    #[error("serial device {device}: busy, another program has it open (close minicom/screen or the other station)")]
    Busy { device: PathBuf },
    #[error("serial device {device}: {message}; is interface.serial.device a serial port, and interface.serial.baud ({baud}) supported?")]
    Open { device: PathBuf, baud: u32, message: String },
    #[error("serial device {device}: {message}; check the cable and adapter")]
    Read { device: PathBuf, message: String },
}

impl SerialError {
    fn from_open(device: &Path, baud: u32, e: tokio_serial::Error) -> Self {
        use tokio_serial::ErrorKind as K;
        let device = device.to_path_buf();
        match e.kind {
            K::Io(io::ErrorKind::NotFound) => Self::NotFound { device },
            K::Io(io::ErrorKind::PermissionDenied) => Self::PermissionDenied { device },
            // serialport maps EBUSY (TIOCEXCL held by another opener) to NoDevice.
            K::NoDevice => Self::Busy { device },
            _ => Self::Open { device, baud, message: e.description },
        }
    }

    fn from_read(device: &Path, e: &io::Error) -> Self {
        let message = match e.raw_os_error() {
            Some(5) => "I/O error, the device was unplugged or the adapter failed".to_string(),
            _ => e.to_string(),
        };
        Self::Read { device: device.to_path_buf(), message }
    }
}

/// One read's worth: the raw bytes and the samples they completed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DecodedChunk {
    pub raw: Bytes,
    pub samples: Vec<Sample>,
}

/// `tokio_util` codec: every byte that arrives is taken (the frame decoder
/// holds any partial frame), and comes back with the samples it completed.
#[derive(Debug, Clone, Default)]
pub struct FrameCodec {
    decoder: FrameDecoder,
}

impl FrameCodec {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn counters(&self) -> DecodeCounters {
        self.decoder.counters()
    }

    /// The stream broke: decide the partial frame (it counts as skipped).
    pub fn finish(&mut self) -> Vec<Sample> {
        let mut out = Vec::new();
        self.decoder.finish(&mut |s| out.push(s));
        out
    }
}

impl Decoder for FrameCodec {
    type Item = DecodedChunk;
    type Error = io::Error;

    fn decode(&mut self, src: &mut BytesMut) -> Result<Option<DecodedChunk>, io::Error> {
        if src.is_empty() {
            return Ok(None);
        }
        let raw = src.split().freeze();
        let mut samples = Vec::with_capacity(raw.len() / 40 + 1);
        self.decoder.push(&raw, &mut |s| samples.push(s));
        Ok(Some(DecodedChunk { raw, samples }))
    }
}

/// The serial IMU source. Build it, then `run` it on a task.
pub struct SerialSource {
    device: PathBuf,
    baud: u32,
    opts: SourceOptions,
    coalesce: Duration,
}

/// How long the port fills after it had nothing more, before the next read: at
/// 2000 Hz (80 kB/s) 40 frames a read, where reading as each frame arrives
/// woke the station 2000 times a second (about what a USB serial adapter's
/// latency timer does anyway: 16 ms on an FTDI by default).
pub const READ_COALESCE: Duration = Duration::from_millis(20);

impl SourceBuilder for SerialSource {
    fn options(&mut self) -> &mut SourceOptions {
        &mut self.opts
    }
}

impl SerialSource {
    pub fn new(device: impl Into<PathBuf>, baud: u32) -> Self {
        Self { device: device.into(), baud, opts: SourceOptions::default(), coalesce: READ_COALESCE }
    }

    /// The pause once the port has nothing more (default [`READ_COALESCE`],
    /// at least 1 ms). A read that returned data is followed by the next at once.
    pub fn with_read_coalesce(mut self, pause: Duration) -> Self {
        self.coalesce = pause.max(Duration::from_millis(1));
        self
    }

    /// Open the port for [`Self::pump`]: exclusive (TIOCEXCL and flock, as
    /// `serialport` opens it), its reads non-blocking, and its input queue
    /// emptied: bytes from before the open (what a previous reader left
    /// unread; a pty keeps them across a close) are not this connection's
    /// data, and would start it with a `seq` gap back to that reader's.
    fn open(&self) -> Result<impl AsRawFd, SerialError> {
        let port = tokio_serial::new(self.device.to_string_lossy(), self.baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None)
            .open_native()
            .map_err(|e| SerialError::from_open(&self.device, self.baud, e))?;
        let fd = port.as_raw_fd();
        // SAFETY: tcflush on the tty fd `port` owns.
        unsafe { libc::tcflush(fd, libc::TCIFLUSH) };
        set_nonblocking(fd).map_err(|e| SerialError::Open {
            device: self.device.clone(),
            baud: self.baud,
            message: e.to_string(),
        })?;
        Ok(port)
    }

    /// Read one open port in batches until it ends or fails (the reason),
    /// or until `cancel` or the sample receiver goes away (`None`).
    ///
    /// The port is read without waiting on it: a read takes whatever has
    /// arrived (up to 64 KiB); a read that returned data is followed by the
    /// next at once, and once the port has nothing it fills for `coalesce`
    /// before the next. Nothing is registered with the reactor, so the
    /// station wakes once per batch, not once per frame the device writes
    /// (2000 a second at 2000 Hz). Each further empty read doubles the pause,
    /// up to [`IDLE_PAUSE_MAX`]; data resets it. The kernel holds the bytes
    /// meanwhile (at 2000 Hz, 20 ms is 1600 bytes).
    ///
    /// Pausing after every short read instead capped the rate: a pty hands
    /// over at most a few KB a read and holds only tens of KB, so a 20-ms
    /// pause after each read held an accelerated simulator (400x asked) to
    /// about 45x, with the station idle.
    #[allow(clippy::too_many_arguments)]
    async fn pump(
        &mut self,
        port: &impl AsRawFd,
        codec: &mut FrameCodec,
        stats: &mut SourceStats,
        tick: &mut tokio::time::Interval,
        samples: &mpsc::Sender<Sample>,
        cancel: &CancellationToken,
        emit: &impl Fn(SourceEvent),
    ) -> Option<String> {
        let dev = self.device.display().to_string();
        let fd = port.as_raw_fd();
        let mut buf = vec![0u8; READ_BUF];
        let mut pause = Duration::ZERO;
        let mut rate = LineRate::new(self.baud);
        // Registered with the reactor only while the stream outruns the line.
        let mut ready: Option<tokio::io::unix::AsyncFd<RawFdRef>> = None;
        loop {
            let on_tick = || {
                stats.decode = codec.counters();
                emit(SourceEvent::Stats(*stats));
            };
            let go_on = match &ready {
                Some(r) if !pause.is_zero() => wait_readable(r, cancel, tick, on_tick).await,
                _ => pause_for(pause, cancel, tick, on_tick).await,
            };
            if !go_on {
                self.drain(fd, &mut buf, codec, stats, samples, emit);
                return None;
            }
            match read_fd(fd, &mut buf) {
                Ok(0) => return Some(format!("serial device {dev}: end of stream (device closed or unplugged)")),
                Ok(n) => {
                    rate.add(n);
                    let batch = take_chunk(codec, &mut self.opts, stats, BytesMut::from(&buf[..n]), emit);
                    if !send_all(samples, batch, cancel).await {
                        return None;
                    }
                    pause = Duration::ZERO;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    pause = (pause * 2).clamp(self.coalesce, IDLE_PAUSE_MAX.max(self.coalesce));
                    match (rate.outruns_the_line(), ready.is_some()) {
                        (true, false) => {
                            // SAFETY: `fd` is `port`'s, open for all of this call, which `ready` does not outlive.
                            ready = unsafe {
                                tokio::io::unix::AsyncFd::register_with_interest(
                                    RawFdRef(fd),
                                    tokio::io::Interest::READABLE,
                                )
                            }
                            .ok()
                        }
                        (false, true) => ready = None,
                        _ => {}
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => pause = Duration::ZERO,
                Err(e) => return Some(SerialError::from_read(&self.device, &e).to_string()),
            }
        }
    }

    /// Stopped: the bytes that have arrived still go to the capture and (as
    /// far as the receiver takes them) on as samples, as a reader that never
    /// paused would have had them; none are left in the port for whoever
    /// opens it next. A few reads at most: a device that keeps writing does
    /// not hold up the stop.
    fn drain(
        &mut self,
        fd: std::os::fd::RawFd,
        buf: &mut [u8],
        codec: &mut FrameCodec,
        stats: &mut SourceStats,
        samples: &mpsc::Sender<Sample>,
        emit: &impl Fn(SourceEvent),
    ) {
        for _ in 0..4 {
            let n = match read_fd(fd, buf) {
                Ok(n) if n > 0 => n,
                _ => return,
            };
            for s in take_chunk(codec, &mut self.opts, stats, BytesMut::from(&buf[..n]), emit) {
                if samples.try_send(s).is_err() {
                    break;
                }
            }
        }
    }

    /// Read until `cancel`, or until the sample receiver is dropped. Returns
    /// the final counters (also sent as a last `Stats` event). Errors only
    /// when the first open fails under [`FirstOpen::FailFast`].
    pub async fn run(
        self,
        samples: mpsc::Sender<Sample>,
        events: mpsc::Sender<SourceEvent>,
        cancel: CancellationToken,
    ) -> Result<SourceStats, SerialError> {
        run_reconnecting(SerialRun { source: self, codec: FrameCodec::new() }, samples, events, cancel).await
    }
}

/// An open port, as [`SerialSource::pump`] reads it.
struct Port(Box<dyn AsRawFd + Send + Sync>);

impl AsRawFd for Port {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.0.as_raw_fd()
    }
}

/// A serial source running: the source and its frame decoder, kept across
/// reconnections (a partial frame at a loss is decided when it is lost).
struct SerialRun {
    source: SerialSource,
    codec: FrameCodec,
}

impl Reconnecting for SerialRun {
    type Conn = Port;
    type Error = SerialError;
    const RETRYING: &'static str = "reconnecting";

    fn device(&self) -> String {
        self.source.device.display().to_string()
    }

    fn options(&self) -> &SourceOptions {
        &self.source.opts
    }

    fn open(&mut self) -> Result<Port, SerialError> {
        Ok(Port(Box::new(self.source.open()?)))
    }

    async fn read(
        &mut self,
        port: Port,
        stats: &mut SourceStats,
        tick: &mut tokio::time::Interval,
        samples: &mpsc::Sender<Sample>,
        cancel: &CancellationToken,
        emit: &impl Fn(SourceEvent),
    ) -> Option<String> {
        self.source.pump(&port, &mut self.codec, stats, tick, samples, cancel, emit).await
    }

    fn lost(&mut self) -> Vec<Sample> {
        self.codec.finish()
    }

    fn finish(
        &mut self,
        samples: &mpsc::Sender<Sample>,
        stats: &SourceStats,
        emit: &impl Fn(SourceEvent),
    ) -> SourceStats {
        let tail = self.codec.finish();
        // Best effort: the receiver may be gone at shutdown.
        for s in tail {
            if samples.try_send(s).is_err() {
                break;
            }
        }
        let stats = SourceStats { decode: self.codec.counters(), ..*stats };
        emit(SourceEvent::Stats(stats));
        stats
    }
}

/// One read's bytes: counted, teed to the capture, then decoded (the same
/// bytes, in the same order, reach the capture and the decoder).
fn take_chunk(
    codec: &mut FrameCodec,
    opts: &mut SourceOptions,
    stats: &mut SourceStats,
    mut raw: BytesMut,
    emit: &impl Fn(SourceEvent),
) -> Vec<Sample> {
    stats.bytes += raw.len() as u64;
    opts.tee(&raw, emit);
    match codec.decode(&mut raw) {
        Ok(Some(chunk)) => chunk.samples,
        _ => Vec::new(),
    }
}

/// The fd of a port the source owns, for a reactor registration that must
/// not close it when dropped.
struct RawFdRef(std::os::fd::RawFd);
impl AsRawFd for RawFdRef {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.0
    }
}

/// The byte rate of the stream against the line's: a serial line carries at
/// most baud/10 bytes a second (8N1), so a faster stream is a pty fed by a
/// simulator running faster than real time. That one is read as it arrives
/// (reactor readiness) rather than in coalesced batches: a pty holds only a
/// few KB, and batching every 20 ms held a 200x simulator to about 15x.
struct LineRate {
    line_bytes_s: f64,
    window_start: std::time::Instant,
    window_bytes: usize,
    fast: bool,
}

impl LineRate {
    /// The window the rate is judged over.
    const WINDOW: Duration = Duration::from_millis(100);

    fn new(baud: u32) -> Self {
        Self {
            line_bytes_s: f64::from(baud) / 10.0,
            window_start: std::time::Instant::now(),
            window_bytes: 0,
            fast: false,
        }
    }

    fn add(&mut self, n: usize) {
        self.window_bytes += n;
        let dt = self.window_start.elapsed();
        if dt >= Self::WINDOW {
            self.fast = self.window_bytes as f64 / dt.as_secs_f64() > 1.5 * self.line_bytes_s;
            (self.window_start, self.window_bytes) = (std::time::Instant::now(), 0);
        }
    }

    /// Judged at a read that found nothing: a window with no data at all is
    /// not fast.
    fn outruns_the_line(&mut self) -> bool {
        if self.window_start.elapsed() >= 2 * Self::WINDOW {
            self.fast = false;
            (self.window_start, self.window_bytes) = (std::time::Instant::now(), 0);
        }
        self.fast
    }
}

/// Until the port has data (or `cancel`), keeping the stats tick.
async fn wait_readable(
    ready: &tokio::io::unix::AsyncFd<RawFdRef>,
    cancel: &CancellationToken,
    tick: &mut tokio::time::Interval,
    mut on_tick: impl FnMut(),
) -> bool {
    loop {
        tokio::select! {
            biased;
            _ = cancel.cancelled() => return false,
            _ = tick.tick() => on_tick(),
            r = ready.readable() => {
                if let Ok(mut guard) = r {
                    // The next read tells; readiness is re-armed by its WouldBlock.
                    guard.clear_ready();
                }
                return true;
            }
        }
    }
}

/// Bytes per read at most.
const READ_BUF: usize = 64 * 1024;
/// The longest pause between reads of a port that has sent nothing (each
/// empty read doubles the pause up to this): a silent port costs a few
/// wake-ups a second, and the first bytes after a silence wait this at most.
const IDLE_PAUSE_MAX: Duration = Duration::from_millis(50);

/// Make the port's reads return at once (`WouldBlock` when nothing has arrived).
fn set_nonblocking(fd: std::os::fd::RawFd) -> io::Result<()> {
    // SAFETY: fcntl on an open fd; only the file status flags change.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) < 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// One read of what has arrived: `Ok(0)` is end of file.
fn read_fd(fd: std::os::fd::RawFd, buf: &mut [u8]) -> io::Result<usize> {
    // SAFETY: reading into a buffer of the given length from an open fd.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    if n < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(n as usize)
    }
}

/// Wait `pause` (zero: only a look at `cancel` and the tick), calling
/// `on_tick` on every tick meanwhile. False on cancellation.
async fn pause_for(
    pause: Duration,
    cancel: &CancellationToken,
    tick: &mut tokio::time::Interval,
    mut on_tick: impl FnMut(),
) -> bool {
    // No pause: no timer either. tokio's timer has a 1-ms resolution, so a
    // zero sleep between reads still cost about a millisecond each, which held
    // an accelerated simulator's pty (a few KB a read) to about 40x.
    if pause.is_zero() {
        if cancel.is_cancelled() {
            return false;
        }
        if std::future::poll_fn(|cx| std::task::Poll::Ready(tick.poll_tick(cx).is_ready())).await {
            on_tick();
        }
        return true;
    }
    let sleep = tokio::time::sleep(pause);
    tokio::pin!(sleep);
    loop {
        tokio::select! {
            biased;
            _ = cancel.cancelled() => return false,
            _ = tick.tick() => on_tick(),
            _ = &mut sleep => return true,
        }
    }
}
