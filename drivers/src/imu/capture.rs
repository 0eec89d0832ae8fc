//! Capture files (docs/icd.md section 3): the station's raw recordings, their JSON
//! sidecars, and readers for serial captures and candump logs.
//!
//! A serial capture is the byte stream exactly as read from the port; a CAN
//! capture is candump's log format. The station's own recordings are
//! captures in that sense plus `<capture>.json` beside them, so a capture
//! made with `cat /dev/ttyUSB0 > run.bin` or `candump -l` replays the same.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde::{Deserialize, Serialize};

use super::can_frame::RxFrame;
use super::frame::{DecodeCounters, FrameDecoder};
use super::sample::Sample;

/// `schema` of the sidecar.
pub const SIDECAR_SCHEMA: &str = "station.capture/1";

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("capture {path} already exists: choose another name or move the old one away")]
    Exists { path: PathBuf },
    #[error(
        "cannot create capture {path}: {source} (check that the directory exists and is writable; see capture.dir)"
    )]
    Create { path: PathBuf, source: io::Error },
    #[error("cannot open capture {path}: {source}")]
    Open { path: PathBuf, source: io::Error },
    #[error("cannot write capture {path}: {source} (is the disk full?)")]
    Write { path: PathBuf, source: io::Error },
    #[error("cannot read capture {path}: {source}")]
    Read { path: PathBuf, source: io::Error },
    #[error("sidecar {path} is not a capture sidecar: {message}")]
    Sidecar { path: PathBuf, message: String },
}

/// What the capture's bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureFormat {
    /// Raw docs/icd.md section 1 bytes.
    Serial,
    /// candump log lines.
    Candump,
}

/// Where the bytes came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CaptureInterface {
    Serial {
        device: String,
        baud: u32,
    },
    Can {
        interface: String,
        id_base: u16,
    },
    /// The simulated IMU (serial frames).
    Sim {
        description: String,
    },
}

impl CaptureInterface {
    pub fn format(&self) -> CaptureFormat {
        match self {
            Self::Serial { .. } | Self::Sim { .. } => CaptureFormat::Serial,
            Self::Can { .. } => CaptureFormat::Candump,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct UnitInfo {
    pub model: String,
    pub serial_number: String,
}

/// The sidecar `<capture>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureMeta {
    pub schema: String,
    pub format: CaptureFormat,
    pub unit: UnitInfo,
    /// SHA-256 of the station config the run used (`Config::digest`).
    pub config_digest: String,
    /// RFC 3339, UTC.
    pub start_time: String,
    pub interface: CaptureInterface,
    /// Free fields other parts fill (run id, path name, ...).
    #[serde(default)]
    pub extra: BTreeMap<String, serde_json::Value>,
    /// Written when the capture is finished.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_time: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bytes: Option<u64>,
}

impl CaptureMeta {
    /// Metadata starting now.
    pub fn new(unit: UnitInfo, config_digest: impl Into<String>, interface: CaptureInterface) -> Self {
        Self {
            schema: SIDECAR_SCHEMA.to_string(),
            format: interface.format(),
            unit,
            config_digest: config_digest.into(),
            start_time: rfc3339(SystemTime::now()),
            interface,
            extra: BTreeMap::new(),
            end_time: None,
            bytes: None,
        }
    }

    /// Read a sidecar.
    pub fn load(path: &Path) -> Result<Self, CaptureError> {
        let text = std::fs::read_to_string(path).map_err(|source| CaptureError::Read { path: path.into(), source })?;
        let meta: Self = serde_json::from_str(&text)
            .map_err(|e| CaptureError::Sidecar { path: path.into(), message: e.to_string() })?;
        if meta.schema != SIDECAR_SCHEMA {
            return Err(CaptureError::Sidecar {
                path: path.into(),
                message: format!("schema '{}', expected '{SIDECAR_SCHEMA}'", meta.schema),
            });
        }
        Ok(meta)
    }

    /// The sidecar of `capture`, if there is one.
    pub fn load_for(capture: &Path) -> Result<Option<Self>, CaptureError> {
        let side = sidecar_path(capture);
        if side.exists() {
            Self::load(&side).map(Some)
        } else {
            Ok(None)
        }
    }
}

/// RFC 3339 UTC with microseconds.
pub fn rfc3339(t: SystemTime) -> String {
    humantime::format_rfc3339_micros(t).to_string()
}

/// `run.bin` -> `run.bin.json`.
pub fn sidecar_path(capture: &Path) -> PathBuf {
    let mut s = capture.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// Somewhere the raw bytes of a live source go (the capture tee).
pub trait RawSink: Send {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), CaptureError>;
}

impl<T: RawSink + ?Sized> RawSink for Box<T> {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), CaptureError> {
        (**self).write_raw(bytes)
    }
}

/// Shared with the task that flushes on a timer.
impl<T: RawSink> RawSink for std::sync::Arc<std::sync::Mutex<T>> {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), CaptureError> {
        // A poisoned lock only means another holder panicked mid-write; the
        // bytes are still worth keeping.
        let mut g = self.lock().unwrap_or_else(|p| p.into_inner());
        g.write_raw(bytes)
    }
}

/// In-memory sink (tests).
impl RawSink for Vec<u8> {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), CaptureError> {
        self.extend_from_slice(bytes);
        Ok(())
    }
}

/// The station's raw capture: the exact bytes (or candump lines), buffered;
/// `flush` on a timer and at shutdown, `finish` at the end of a run. The
/// sidecar is written at creation, so a crash still leaves the metadata.
#[derive(Debug)]
pub struct CaptureWriter {
    path: PathBuf,
    out: BufWriter<File>,
    meta: CaptureMeta,
    bytes: u64,
}

impl CaptureWriter {
    /// Create `path` (never overwrites) and its sidecar.
    pub fn create(path: impl Into<PathBuf>, meta: CaptureMeta) -> Result<Self, CaptureError> {
        let path = path.into();
        let file = OpenOptions::new().write(true).create_new(true).open(&path).map_err(|source| {
            if source.kind() == io::ErrorKind::AlreadyExists {
                CaptureError::Exists { path: path.clone() }
            } else {
                CaptureError::Create { path: path.clone(), source }
            }
        })?;
        let mut w = Self { path, out: BufWriter::with_capacity(256 * 1024, file), meta, bytes: 0 };
        w.write_sidecar()?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn sidecar_path(&self) -> PathBuf {
        sidecar_path(&self.path)
    }

    pub fn meta(&self) -> &CaptureMeta {
        &self.meta
    }

    /// Set a free sidecar field; written by the next `write_sidecar` or `finish`.
    pub fn set_extra(&mut self, key: impl Into<String>, value: serde_json::Value) {
        self.meta.extra.insert(key.into(), value);
    }

    pub fn bytes_written(&self) -> u64 {
        self.bytes
    }

    /// Append raw bytes, exactly.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), CaptureError> {
        self.out.write_all(bytes).map_err(|source| CaptureError::Write { path: self.path.clone(), source })?;
        self.bytes += bytes.len() as u64;
        Ok(())
    }

    /// Append one candump log line for a received frame.
    pub fn write_can(&mut self, frame: &RxFrame, interface: &str) -> Result<(), CaptureError> {
        let mut line = String::with_capacity(48);
        format_candump(frame, interface, &mut line);
        self.write(line.as_bytes())
    }

    /// Hand the buffered bytes to the OS (the daemon's timer and shutdown).
    pub fn flush(&mut self) -> Result<(), CaptureError> {
        self.out.flush().map_err(|source| CaptureError::Write { path: self.path.clone(), source })
    }

    /// Rewrite the sidecar (atomically: `crate::atomic`).
    pub fn write_sidecar(&mut self) -> Result<(), CaptureError> {
        let side = self.sidecar_path();
        let text = serde_json::to_string_pretty(&self.meta)
            .map_err(|e| CaptureError::Write { path: side.clone(), source: io::Error::other(e) })?;
        crate::atomic::write_atomically(&side, (text + "\n").as_bytes())
            .map_err(|source| CaptureError::Write { path: side, source })
    }

    /// Flush, sync to disk, and complete the sidecar (end time, size).
    pub fn finish(mut self) -> Result<CaptureMeta, CaptureError> {
        self.flush()?;
        self.out.get_ref().sync_all().map_err(|source| CaptureError::Write { path: self.path.clone(), source })?;
        self.meta.end_time = Some(rfc3339(SystemTime::now()));
        self.meta.bytes = Some(self.bytes);
        self.write_sidecar()?;
        Ok(self.meta.clone())
    }
}

impl RawSink for CaptureWriter {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), CaptureError> {
        self.write(bytes)
    }
}

// ---------------------------------------------------------------------------
// Serial captures.

/// Streams the samples of a serial capture, 64 KiB at a time.
pub struct SerialCaptureReader<R: Read = File> {
    path: PathBuf,
    src: R,
    buf: Box<[u8]>,
    decoder: FrameDecoder,
    ready: std::collections::VecDeque<Sample>,
    done: bool,
    bytes_read: u64,
}

impl SerialCaptureReader<File> {
    pub fn open(path: impl Into<PathBuf>) -> Result<Self, CaptureError> {
        let path = path.into();
        let file = File::open(&path).map_err(|source| CaptureError::Open { path: path.clone(), source })?;
        if let Ok(m) = file.metadata() {
            if m.is_dir() {
                return Err(CaptureError::Open { path, source: io::Error::other("is a directory") });
            }
        }
        Ok(Self::new(path, file))
    }
}

impl<R: Read> SerialCaptureReader<R> {
    /// Read from any byte source; `path` names it in errors.
    pub fn new(path: impl Into<PathBuf>, src: R) -> Self {
        Self {
            path: path.into(),
            src,
            buf: vec![0u8; 64 * 1024].into_boxed_slice(),
            decoder: FrameDecoder::new(),
            ready: std::collections::VecDeque::with_capacity(2048),
            done: false,
            bytes_read: 0,
        }
    }

    /// The next sample, `None` at the end of the capture.
    pub fn next_sample(&mut self) -> Result<Option<Sample>, CaptureError> {
        loop {
            if let Some(s) = self.ready.pop_front() {
                return Ok(Some(s));
            }
            if self.done {
                return Ok(None);
            }
            let n = loop {
                match self.src.read(&mut self.buf) {
                    Ok(n) => break n,
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Err(source) => {
                        self.done = true;
                        return Err(CaptureError::Read { path: self.path.clone(), source });
                    }
                }
            };
            let ready = &mut self.ready;
            if n == 0 {
                self.done = true;
                self.decoder.finish(&mut |s| ready.push_back(s));
            } else {
                self.bytes_read += n as u64;
                self.decoder.push(&self.buf[..n], &mut |s| ready.push_back(s));
            }
        }
    }

    /// Counters so far (final once the reader has returned `None`).
    pub fn counters(&self) -> DecodeCounters {
        self.decoder.counters()
    }

    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }
}

impl<R: Read> Iterator for SerialCaptureReader<R> {
    type Item = Result<Sample, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_sample().transpose()
    }
}

/// Open a serial capture as a stream of samples (see [`SerialCaptureReader`]).
pub fn read_serial_capture(path: impl Into<PathBuf>) -> Result<SerialCaptureReader, CaptureError> {
    SerialCaptureReader::open(path)
}

// ---------------------------------------------------------------------------
// candump logs.

/// Append `(sec.usec) iface ID#DATA\n`, as `candump -l` writes it.
pub fn format_candump(frame: &RxFrame, interface: &str, out: &mut String) {
    use std::fmt::Write as _;
    let secs = frame.rx_time_us.div_euclid(1_000_000);
    let us = frame.rx_time_us.rem_euclid(1_000_000);
    let _ = write!(out, "({secs}.{us:06}) {interface} ");
    if frame.extended {
        let _ = write!(out, "{:08X}#", frame.id & 0x1FFF_FFFF);
    } else {
        let _ = write!(out, "{:03X}#", frame.id & 0x7FF);
    }
    for b in frame.payload() {
        let _ = write!(out, "{b:02X}");
    }
    out.push('\n');
}

/// Why a candump line was not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CandumpLine {
    Frame(RxFrame),
    /// A valid line the station does not use (remote or CAN FD frame).
    Ignored,
    Bad(&'static str),
}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// Parse one candump log line. Never panics.
pub fn parse_candump_line(line: &str) -> CandumpLine {
    let line = line.trim();
    let Some(rest) = line.strip_prefix('(') else { return CandumpLine::Bad("no '(' timestamp") };
    let Some((ts, rest)) = rest.split_once(')') else { return CandumpLine::Bad("no ')' after the timestamp") };
    let Some((sec, frac)) = ts.split_once('.') else { return CandumpLine::Bad("timestamp without '.'") };
    if sec.is_empty() || sec.len() > 12 || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return CandumpLine::Bad("timestamp seconds are not a number");
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return CandumpLine::Bad("timestamp fraction is not a number");
    }
    let (Ok(sec), Ok(frac_v)) = (sec.parse::<i64>(), frac.parse::<i64>()) else {
        return CandumpLine::Bad("timestamp out of range");
    };
    // Scale the fraction to microseconds whatever its digit count.
    let us = match frac.len() {
        n if n <= 6 => frac_v * 10i64.pow(6 - n as u32),
        n => frac_v / 10i64.pow(n as u32 - 6),
    };
    let rx_time_us = sec * 1_000_000 + us;
    let mut tokens = rest.split_ascii_whitespace();
    let Some(_iface) = tokens.next() else { return CandumpLine::Bad("no interface name") };
    let Some(frame) = tokens.next() else { return CandumpLine::Bad("no frame after the interface") };
    let Some((id_s, data_s)) = frame.split_once('#') else { return CandumpLine::Bad("frame without '#'") };
    let extended = match id_s.len() {
        1..=3 => false,
        8 => true,
        _ => return CandumpLine::Bad("id is neither 3 (standard) nor 8 (extended) hex digits"),
    };
    let mut id = 0u32;
    for c in id_s.bytes() {
        let Some(v) = hex_val(c) else { return CandumpLine::Bad("id is not hex") };
        id = (id << 4) | u32::from(v);
    }
    if (!extended && id > 0x7FF) || id > 0x1FFF_FFFF {
        return CandumpLine::Bad("id out of range");
    }
    if data_s.starts_with('#') || data_s.starts_with('R') || data_s.starts_with('r') {
        return CandumpLine::Ignored;
    }
    let d = data_s.as_bytes();
    if d.len() % 2 != 0 {
        return CandumpLine::Bad("odd number of data hex digits");
    }
    if d.len() > 16 {
        return CandumpLine::Bad("more than 8 data bytes");
    }
    let mut data = [0u8; 8];
    for (i, pair) in d.chunks_exact(2).enumerate() {
        let (Some(h), Some(l)) = (hex_val(pair[0]), hex_val(pair[1])) else {
            return CandumpLine::Bad("data is not hex");
        };
        data[i] = (h << 4) | l;
    }
    CandumpLine::Frame(RxFrame { rx_time_us, id, extended, len: (d.len() / 2) as u8, data })
}

/// How much of a candump log was usable.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CandumpStats {
    pub lines: u64,
    pub frames: u64,
    pub ignored_lines: u64,
    pub bad_lines: u64,
    /// The first bad lines (1-based numbers) and why.
    pub first_bad: Vec<(u64, &'static str)>,
}

const FIRST_BAD_KEPT: usize = 20;

/// No candump line (classic CAN or CAN FD, with its timestamp and
/// interface) is longer than this; a longer one is a bad line, read past
/// without holding it, so a file with no newlines is read in bounded memory.
const MAX_CANDUMP_LINE: usize = 512;

/// A line without its end this long after its start: not a text log at all
/// (`/dev/zero`, a binary capture given by mistake).
const MAX_CANDUMP_SKIP: usize = 1 << 20;

/// `read_until(b'\n')` that keeps at most `max + 1` bytes of the line in
/// `buf` (more means: too long) and skips the rest of it, up to
/// [`MAX_CANDUMP_SKIP`] bytes: beyond that it is an `InvalidData` error.
/// Returns the bytes consumed (0 at the end).
fn read_line_bounded<R: BufRead>(src: &mut R, buf: &mut Vec<u8>, max: usize) -> io::Result<usize> {
    let mut consumed = 0;
    loop {
        let (done, used) = {
            let avail = match src.fill_buf() {
                Ok(a) => a,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if avail.is_empty() {
                return Ok(consumed);
            }
            let (chunk, done) = match avail.iter().position(|&b| b == b'\n') {
                Some(i) => (&avail[..=i], true),
                None => (avail, false),
            };
            let room = (max + 1).saturating_sub(buf.len());
            buf.extend_from_slice(&chunk[..chunk.len().min(room)]);
            (done, chunk.len())
        };
        src.consume(used);
        consumed += used;
        if done {
            return Ok(consumed);
        }
        if consumed > MAX_CANDUMP_SKIP {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "no end of line in 1 MiB: this is not a candump log (candump -l writes one; a serial capture is read without --can)",
            ));
        }
    }
}

/// Streams the frames of a candump log, skipping (and counting) bad lines;
/// warns once at the end with their line numbers.
pub struct CandumpReader<R: BufRead = BufReader<File>> {
    path: PathBuf,
    src: R,
    line: Vec<u8>,
    stats: CandumpStats,
    done: bool,
}

impl CandumpReader<BufReader<File>> {
    pub fn open(path: impl Into<PathBuf>) -> Result<Self, CaptureError> {
        let path = path.into();
        let file = File::open(&path).map_err(|source| CaptureError::Open { path: path.clone(), source })?;
        if let Ok(m) = file.metadata() {
            if m.is_dir() {
                return Err(CaptureError::Open { path, source: io::Error::other("is a directory") });
            }
        }
        Ok(Self::new(path, BufReader::with_capacity(64 * 1024, file)))
    }
}

impl<R: BufRead> CandumpReader<R> {
    pub fn new(path: impl Into<PathBuf>, src: R) -> Self {
        Self { path: path.into(), src, line: Vec::with_capacity(64), stats: CandumpStats::default(), done: false }
    }

    pub fn stats(&self) -> &CandumpStats {
        &self.stats
    }

    /// The next frame, `None` at the end of the log.
    pub fn next_frame(&mut self) -> Result<Option<RxFrame>, CaptureError> {
        while !self.done {
            self.line.clear();
            let n = match read_line_bounded(&mut self.src, &mut self.line, MAX_CANDUMP_LINE) {
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(source) => {
                    self.done = true;
                    return Err(CaptureError::Read { path: self.path.clone(), source });
                }
            };
            if n == 0 {
                self.done = true;
                self.warn_bad();
                break;
            }
            self.stats.lines += 1;
            let parsed = match std::str::from_utf8(&self.line) {
                _ if self.line.len() > MAX_CANDUMP_LINE => CandumpLine::Bad("longer than any candump line (512 bytes)"),
                Ok(s) if s.trim().is_empty() => continue,
                Ok(s) => parse_candump_line(s),
                Err(_) => CandumpLine::Bad("not UTF-8 text"),
            };
            match parsed {
                CandumpLine::Frame(f) => {
                    self.stats.frames += 1;
                    return Ok(Some(f));
                }
                CandumpLine::Ignored => self.stats.ignored_lines += 1,
                CandumpLine::Bad(why) => {
                    self.stats.bad_lines += 1;
                    if self.stats.first_bad.len() < FIRST_BAD_KEPT {
                        self.stats.first_bad.push((self.stats.lines, why));
                    }
                }
            }
        }
        Ok(None)
    }

    fn warn_bad(&self) {
        if self.stats.bad_lines == 0 {
            return;
        }
        let lines: Vec<String> = self.stats.first_bad.iter().map(|(n, why)| format!("{n} ({why})")).collect();
        let more = if self.stats.bad_lines > self.stats.first_bad.len() as u64 { ", ..." } else { "" };
        tracing::warn!(
            "candump log {}: skipped {} unparseable line(s) of {}: line {}{more}",
            self.path.display(),
            self.stats.bad_lines,
            self.stats.lines,
            lines.join(", line "),
        );
    }
}

impl<R: BufRead> Iterator for CandumpReader<R> {
    type Item = Result<RxFrame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_frame().transpose()
    }
}

/// Guess a capture's format: its sidecar if present, else whether the
/// first non-blank line parses as candump.
pub fn detect_format(path: &Path) -> Result<CaptureFormat, CaptureError> {
    if let Ok(Some(meta)) = CaptureMeta::load_for(path) {
        return Ok(meta.format);
    }
    let mut file = File::open(path).map_err(|source| CaptureError::Open { path: path.into(), source })?;
    let mut head = [0u8; 512];
    let mut n = 0;
    while n < head.len() {
        match file.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(source) => return Err(CaptureError::Read { path: path.into(), source }),
        }
    }
    let text = String::from_utf8_lossy(&head[..n]);
    let first = text.lines().find(|l| !l.trim().is_empty());
    Ok(match first.map(parse_candump_line) {
        Some(CandumpLine::Frame(_)) | Some(CandumpLine::Ignored) => CaptureFormat::Candump,
        _ => CaptureFormat::Serial,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_line_roundtrip() {
        let f = RxFrame::standard(1_700_000_000_123_456, 0x181, [1, 2, 3, 4, 5, 6, 7, 8]);
        let mut s = String::new();
        format_candump(&f, "can0", &mut s);
        assert_eq!(s, "(1700000000.123456) can0 181#0102030405060708\n");
        assert_eq!(parse_candump_line(&s), CandumpLine::Frame(f));
    }
}
