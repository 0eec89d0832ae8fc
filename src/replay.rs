//! The one place a capture becomes a result: `station replay`, the daemon's
//! final passes (stage 1 and 2) and the tests all come here, so "live
//! equals replay" is one code path.
//!
//! A capture is raw serial bytes (docs/icd.md section 1) or a candump log (ICD
//! sections 2 and 3). Its format comes from the caller's `--can`, else its
//! sidecar, else its first bytes. A read error ends the stream and is the
//! replay's error, never a short result.

use std::cell::Cell;
use std::path::{Path, PathBuf};

use station_drivers::imu::can::CanAssembler;
use station_drivers::imu::capture::{
    parse_candump_line, sidecar_path, CandumpLine, CandumpReader, CaptureError, CaptureFormat, CaptureMeta,
    SerialCaptureReader,
};
use station_drivers::imu::Sample;

use crate::config::{Config, InterfaceKind};

use crate::engine::frontend::FrontEnd;
use crate::engine::{EngineError, Event, FrontEndBlock};
use crate::result::{AccelStage1Result, CalibrationResult};
use crate::stage1::{Stage1Error, Stage1Outcome};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    // The capture's own errors name its file already.
    #[error("{source}")]
    Open { path: PathBuf, source: CaptureError },
    #[error("reading {path}: {source}")]
    Read { path: PathBuf, source: CaptureError },
    #[error("{source}")]
    Sidecar { path: PathBuf, source: CaptureError },
    #[error("{path} has no sidecar ({sidecar}): a stage-1 recording needs the table-reported positions it carries")]
    NoSidecar { path: PathBuf, sidecar: PathBuf },
    #[error("{path}: not a stage-1 recording: {source}")]
    NotStage1 { path: PathBuf, source: Stage1Error },
    #[error("replaying {path}: {source}")]
    Engine { path: PathBuf, source: EngineError },
    #[error("stage 1 over {path}: {source}")]
    Stage1 { path: PathBuf, source: Stage1Error },
}

/// A capture on disk, its format known.
#[derive(Debug, Clone)]
pub struct Capture {
    pub path: PathBuf,
    pub format: CaptureFormat,
    /// The station's sidecar (unit, config digest, stage-1 positions), if any.
    pub meta: Option<CaptureMeta>,
}

impl Capture {
    /// `candump`: the caller says it is a candump log (`--can`). A sidecar
    /// that cannot be read is a warning for stage 2 (the bytes are what
    /// count), an error for stage 1 (its positions are in it).
    pub fn open(path: &Path, candump: bool) -> Result<Self, ReplayError> {
        let meta = match CaptureMeta::load_for(path) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("{}: the sidecar cannot be read ({e}); replaying the bytes alone", path.display());
                None
            }
        };
        let format = if candump {
            CaptureFormat::Candump
        } else if let Some(m) = &meta {
            m.format
        } else {
            sniff(path)?
        };
        Ok(Self { path: path.to_path_buf(), format, meta })
    }

    /// The unit's serial number from the sidecar.
    pub fn serial_number(&self) -> Option<&str> {
        self.meta.as_ref().map(|m| m.unit.serial_number.as_str())
    }

    /// A fresh pass over the samples (CAN ones assembled per docs/icd.md section 2
    /// with `cfg`'s id base and rate).
    pub fn samples(&self, cfg: &Config) -> Result<Samples, ReplayError> {
        let decoder = self.decoder(cfg)?;
        Samples::read_ahead(decoder).map_err(|e| self.spawn_error(e))
    }

    /// One pass of `front` over the capture's samples, run on the thread
    /// that decodes them: the engine's side gets the increments only.
    pub fn increments(&self, cfg: &Config, front: FrontEnd) -> Result<Increments, ReplayError> {
        let decoder = self.decoder(cfg)?;
        Increments::read_ahead(decoder, front).map_err(|e| self.spawn_error(e))
    }

    fn spawn_error(&self, e: std::io::Error) -> ReplayError {
        ReplayError::Open { path: self.path.clone(), source: CaptureError::Read { path: self.path.clone(), source: e } }
    }

    fn decoder(&self, cfg: &Config) -> Result<Decoder, ReplayError> {
        let open = |source| ReplayError::Open { path: self.path.clone(), source };
        Ok(Decoder(Box::new(match self.format {
            CaptureFormat::Serial => Inner::Serial(SerialCaptureReader::open(&self.path).map_err(open)?),
            CaptureFormat::Candump => Inner::Can {
                reader: CandumpReader::open(&self.path).map_err(open)?,
                assembler: CanAssembler::new(cfg.interface.can.id_base, cfg.imu.sample_rate_hz),
                ready: std::collections::VecDeque::new(),
                finished: false,
            },
        })))
    }

    /// `cfg` as this capture needs it: a candump capture came over CAN
    /// whatever the live interface is, so the unit stripped its dither
    /// (docs/icd.md section 2) and the default is no stripping unless
    /// `interface.strip_dither` says otherwise.
    pub fn config_for(&self, cfg: &Config) -> Config {
        let mut cfg = cfg.clone();
        if self.format == CaptureFormat::Candump {
            cfg.interface.kind = InterfaceKind::Can;
        }
        cfg
    }
}

/// A capture without a sidecar: a candump log starts with a candump line;
/// anything else is taken for serial bytes (whose decoder resynchronises).
fn sniff(path: &Path) -> Result<CaptureFormat, ReplayError> {
    use std::io::Read;
    let mut head = Vec::with_capacity(512);
    std::fs::File::open(path).and_then(|f| f.take(512).read_to_end(&mut head)).map_err(|source| ReplayError::Open {
        path: path.to_path_buf(),
        source: CaptureError::Open { path: path.to_path_buf(), source },
    })?;
    let first = head.split(|&b| b == b'\n').next().and_then(|l| std::str::from_utf8(l).ok());
    Ok(match first.map(parse_candump_line) {
        Some(CandumpLine::Frame(_)) | Some(CandumpLine::Ignored) => CaptureFormat::Candump,
        _ => CaptureFormat::Serial,
    })
}

/// One pass over a capture's samples; a read error is an `Err` item, after
/// which the stream ends. The file is read and decoded on a thread of its
/// own, [`READ_AHEAD_BLOCK`] samples at a time, a few blocks ahead of the
/// engine, so that decoding and the filter overlap (the order of the
/// samples, and so the result, is the same as decoding in line).
pub struct Samples {
    blocks: std::sync::mpsc::Receiver<Block>,
    current: std::vec::IntoIter<Sample>,
    error: Option<CaptureError>,
}

/// Samples decoded ahead, and the read error that ended them (if any).
type Block = (Vec<Sample>, Option<CaptureError>);

/// Samples per block handed from the decoding thread to the engine.
pub const READ_AHEAD_BLOCK: usize = 8192;
/// Blocks decoded ahead of the engine at most (about 1.2 MB of samples).
const READ_AHEAD_BLOCKS: usize = 4;

impl Samples {
    fn read_ahead(mut decoder: Decoder) -> std::io::Result<Self> {
        let (tx, blocks) = std::sync::mpsc::sync_channel::<Block>(READ_AHEAD_BLOCKS);
        let spawned = std::thread::Builder::new().name("capture-decode".into()).spawn(move || loop {
            let mut block = Vec::with_capacity(READ_AHEAD_BLOCK);
            let mut error = None;
            while block.len() < READ_AHEAD_BLOCK {
                match decoder.next() {
                    Some(Ok(s)) => block.push(s),
                    Some(Err(e)) => {
                        error = Some(e);
                        break;
                    }
                    None => break,
                }
            }
            let last = error.is_some() || block.len() < READ_AHEAD_BLOCK;
            // The engine stopped reading (its pass ended early): so do we.
            if tx.send((block, error)).is_err() || last {
                return;
            }
        });
        spawned?;
        Ok(Self { blocks, current: Vec::new().into_iter(), error: None })
    }
}

impl Iterator for Samples {
    type Item = Result<Sample, CaptureError>;
    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(s) = self.current.next() {
                return Some(Ok(s));
            }
            if let Some(e) = self.error.take() {
                return Some(Err(e));
            }
            let (block, error) = self.blocks.recv().ok()?;
            self.current = block.into_iter();
            self.error = error;
        }
    }
}

/// One pass of the front-end over a capture: [`FrontEndBlock`]s of
/// [`READ_AHEAD_BLOCK`] samples, decoded and filtered on a thread of their
/// own a few blocks ahead of the engine. A read error is an `Err` item
/// (the block it cut is dropped), after which the stream ends.
pub struct Increments {
    blocks: std::sync::mpsc::Receiver<Result<FrontEndBlock, CaptureError>>,
    done: bool,
}

impl Increments {
    fn read_ahead(decoder: Decoder, front: FrontEnd) -> std::io::Result<Self> {
        let (tx, blocks) = std::sync::mpsc::sync_channel(READ_AHEAD_BLOCKS);
        std::thread::Builder::new().name("capture-front-end".into()).spawn(move || {
            let error = Cell::new(None);
            let samples = stop_at_error(decoder, &error);
            // The engine stopped reading (its pass ended early): so do we.
            crate::engine::run_front_end(front, samples, READ_AHEAD_BLOCK, &mut |block| {
                let item = match error.take() {
                    Some(e) => Err(e),
                    None => Ok(block),
                };
                let last = item.is_err();
                tx.send(item).is_ok() && !last
            });
        })?;
        Ok(Self { blocks, done: false })
    }
}

impl Iterator for Increments {
    type Item = Result<FrontEndBlock, CaptureError>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let item = self.blocks.recv().ok()?;
        self.done = item.is_err();
        Some(item)
    }
}

/// The decoding itself, on the read-ahead thread.
struct Decoder(Box<Inner>);

// Boxed whole in `Decoder`: one allocation per pass.
#[allow(clippy::large_enum_variant)]
enum Inner {
    Serial(SerialCaptureReader),
    Can { reader: CandumpReader, assembler: CanAssembler, ready: std::collections::VecDeque<Sample>, finished: bool },
}

impl Iterator for Decoder {
    type Item = Result<Sample, CaptureError>;
    fn next(&mut self) -> Option<Self::Item> {
        match &mut *self.0 {
            Inner::Serial(r) => r.next_sample().transpose(),
            Inner::Can { reader, assembler, ready, finished } => {
                while ready.is_empty() && !*finished {
                    match reader.next_frame() {
                        Ok(Some(f)) => assembler.push(&f, &mut |s| ready.push_back(s)),
                        Ok(None) => {
                            assembler.finish(&mut |s| ready.push_back(s));
                            *finished = true;
                        }
                        Err(e) => {
                            *finished = true;
                            return Some(Err(e));
                        }
                    }
                }
                ready.pop_front().map(Ok)
            }
        }
    }
}

/// `samples` up to the first error, which is kept in `error`; `alive` is
/// called every [`ALIVE_EVERY_SAMPLES`] (the daemon's watchdog: a pass that
/// moves says so, a stuck one does not).
fn until_error<'a>(
    samples: Samples,
    error: &'a Cell<Option<CaptureError>>,
    alive: &'a dyn Fn(),
) -> impl Iterator<Item = Sample> + 'a {
    let mut n = 0u64;
    stop_at_error(samples, error).inspect(move |_| {
        if n.is_multiple_of(ALIVE_EVERY_SAMPLES) {
            alive();
        }
        n += 1;
    })
}

/// [`until_error`] for front-end blocks; `alive` is called for each.
fn blocks_until_error<'a>(
    blocks: Increments,
    error: &'a Cell<Option<CaptureError>>,
    alive: &'a dyn Fn(),
) -> impl Iterator<Item = FrontEndBlock> + 'a {
    stop_at_error(blocks, error).inspect(move |_| alive())
}

/// `items` up to the first error, which is kept in `error`.
fn stop_at_error<'a, T>(
    items: impl Iterator<Item = Result<T, CaptureError>> + 'a,
    error: &'a Cell<Option<CaptureError>>,
) -> impl Iterator<Item = T> + 'a {
    items.map_while(move |item| match item {
        Ok(x) => Some(x),
        Err(e) => {
            error.set(Some(e));
            None
        }
    })
}

/// Samples between two calls of a long computation's `alive`.
pub const ALIVE_EVERY_SAMPLES: u64 = 1 << 16;

/// Stage 2 over a capture: `passes` passes of the engine, pass n+1
/// compensated by pass n, with stage-1 `stage1` applied; the last pass's
/// convergence history is in `run.convergence` and `run.capture` names the
/// capture. `events` sees every engine event; `alive` is called as the
/// samples go by.
pub fn stage2(
    cfg: &Config,
    capture: &Capture,
    stage1: Option<&AccelStage1Result>,
    passes: u32,
    events: &mut dyn FnMut(u32, &Event),
    alive: &dyn Fn(),
) -> Result<CalibrationResult, ReplayError> {
    let cfg = capture.config_for(cfg);
    let error = Cell::new(None);
    // The front-end runs on each pass's decoding thread, the filter here.
    let passes_over = |cfg: &Config, events: &mut dyn FnMut(u32, &Event)| {
        let engine_cfg = cfg.engine();
        let open = |_pass: u32| -> Result<_, ReplayError> {
            let front = FrontEnd::new(&engine_cfg, stage1)
                .map_err(|e| ReplayError::Engine { path: capture.path.clone(), source: e.into() })?;
            Ok(blocks_until_error(capture.increments(cfg, front)?, &error, alive))
        };
        crate::engine::calibrate_increments(&engine_cfg, stage1, passes, open, events)
    };
    // The run's own dwell noise first (filter.noise): recorded either way,
    // the filter's when "measured" (src/noise/dwell.rs).
    let recorded = |cfg: &Config, events: &mut dyn FnMut(u32, &Event)| -> Result<CalibrationResult, EngineError> {
        let samples = capture.samples(cfg).map_err(|e| EngineError::Source { pass: 1, message: e.to_string() })?;
        let noise = crate::noise::dwell::RunNoise::measure(cfg, until_error(samples, &error, alive));
        let cfg = noise.apply(cfg);
        crate::report::with_noise(passes, |events| passes_over(&cfg, events), events, || noise)
    };
    let result = if cfg.filter.noise == crate::engine::NoiseSource::Datasheet {
        // The run's noise is only recorded (the filter keeps the data
        // sheet's): measured from a stream of its own on another thread,
        // beside the passes, where it was a whole extra pass before them.
        // The same samples and the same code: the same result to the bit.
        // (No thread to be had: the passes after the measurement, as before.)
        let stream = capture.samples(&cfg)?;
        std::thread::scope(|scope| {
            let measure = || crate::noise::dwell::RunNoise::measure(&cfg, stream.map_while(Result::ok));
            match std::thread::Builder::new().name("dwell-noise".into()).spawn_scoped(scope, measure) {
                Ok(measuring) => {
                    let joined = || measuring.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic));
                    crate::report::with_noise(passes, |events| passes_over(&cfg, events), events, joined)
                }
                Err(_) => recorded(&cfg, events),
            }
        })
    } else {
        recorded(&cfg, events)
    };
    if let Some(source) = error.take() {
        return Err(ReplayError::Read { path: capture.path.clone(), source });
    }
    let mut result = result.map_err(|source| ReplayError::Engine { path: capture.path.clone(), source })?;
    result.run.insert("capture".into(), capture.path.display().to_string().into());
    Ok(result)
}

/// [`stage2`] over the capture at `path` with `filter.passes` and no
/// stage-1 compensation, nothing watched: the shortest way to a result.
pub fn stage2_file(cfg: &Config, path: &Path) -> Result<CalibrationResult, ReplayError> {
    stage2(cfg, &Capture::open(path, false)?, None, cfg.filter.passes, &mut |_, _| {}, &|| {})
}

/// Stage 1 over a recording whose sidecar carries the table-reported
/// positions (`stage1_positions`); the result names the unit, the capture
/// and the run as the sidecar does.
pub fn stage1(
    cfg: &Config,
    capture: &Capture,
    alive: &dyn Fn(),
) -> Result<(Stage1Outcome, CalibrationResult), ReplayError> {
    let path = || capture.path.clone();
    let meta = match &capture.meta {
        Some(m) => m,
        // Told apart from "no sidecar": one that cannot be read says why.
        None => {
            return Err(match CaptureMeta::load_for(&capture.path) {
                Err(source) => ReplayError::Sidecar { path: path(), source },
                Ok(_) => ReplayError::NoSidecar { path: path(), sidecar: sidecar_path(&capture.path) },
            })
        }
    };
    let positions = crate::stage1::positions_from_sidecar(&meta.extra)
        .map_err(|source| ReplayError::NotStage1 { path: path(), source })?;
    let error = Cell::new(None);
    let samples = until_error(capture.samples(cfg)?, &error, alive);
    let outcome = crate::stage1::run_replay(cfg, samples, positions);
    alive();
    if let Some(source) = error.take() {
        return Err(ReplayError::Read { path: path(), source });
    }
    let outcome = outcome.map_err(|source| ReplayError::Stage1 { path: path(), source })?;
    let mut result = outcome.to_result(cfg);
    result.imu.serial_number = meta.unit.serial_number.clone();
    result.imu.model = meta.unit.model.clone();
    result.run.insert("capture".into(), capture.path.display().to_string().into());
    for k in ["run", "simulated", "sim_seed"] {
        if let Some(v) = meta.extra.get(k) {
            result.run.insert(if k == "run" { "run_id".into() } else { k.into() }, v.clone());
        }
    }
    Ok((outcome, result))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_capture_without_sidecar_is_told_by_its_first_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("bus.log");
        std::fs::write(&log, "(1700000000.000100) can0 180#0011223344556677\n").unwrap();
        assert_eq!(Capture::open(&log, false).unwrap().format, CaptureFormat::Candump);
        let bin = dir.path().join("port.bin");
        std::fs::write(&bin, [0xAA, 0x55, 0x01, 0x22]).unwrap();
        assert_eq!(Capture::open(&bin, false).unwrap().format, CaptureFormat::Serial);
        // The caller's word wins.
        assert_eq!(Capture::open(&bin, true).unwrap().format, CaptureFormat::Candump);
        assert!(matches!(Capture::open(&dir.path().join("none"), false), Err(ReplayError::Open { .. })));
    }
}
