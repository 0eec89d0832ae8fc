//! A recorded capture as a stream of samples, for the engine's passes over
//! it (`station replay`, the daemon's final pass): raw serial bytes (ICD
//! section 1) or a candump log (ICD section 2).

use std::path::Path;

use station_drivers::imu::can::CanAssembler;
use station_drivers::imu::capture::{CandumpReader, CaptureError, SerialCaptureReader};
use station_drivers::imu::Sample;

/// The samples of a serial capture; a read error ends the stream and is
/// kept for the caller to report.
struct SerialSamples {
    reader: SerialCaptureReader,
    error: std::rc::Rc<std::cell::RefCell<Option<String>>>,
}

impl Iterator for SerialSamples {
    type Item = Sample;
    fn next(&mut self) -> Option<Sample> {
        match self.reader.next_sample() {
            Ok(s) => s,
            Err(e) => {
                *self.error.borrow_mut() = Some(e.to_string());
                None
            }
        }
    }
}

/// The samples of a candump capture, assembled per ICD section 2; a read
/// error ends the stream and is kept for the caller to report.
struct CanSamples {
    reader: CandumpReader,
    assembler: CanAssembler,
    ready: std::collections::VecDeque<Sample>,
    finished: bool,
    error: std::rc::Rc<std::cell::RefCell<Option<String>>>,
}

impl CanSamples {
    fn open(
        path: &Path,
        id_base: u16,
        sample_rate_hz: f64,
        error: std::rc::Rc<std::cell::RefCell<Option<String>>>,
    ) -> Result<Self, CaptureError> {
        Ok(Self {
            reader: CandumpReader::open(path)?,
            assembler: CanAssembler::new(id_base, sample_rate_hz),
            ready: std::collections::VecDeque::new(),
            finished: false,
            error,
        })
    }
}

impl Iterator for CanSamples {
    type Item = Sample;
    fn next(&mut self) -> Option<Sample> {
        while self.ready.is_empty() && !self.finished {
            let ready = &mut self.ready;
            match self.reader.next_frame() {
                Ok(Some(f)) => self.assembler.push(&f, &mut |s| ready.push_back(s)),
                Ok(None) => {
                    self.assembler.finish(&mut |s| ready.push_back(s));
                    self.finished = true;
                }
                Err(e) => {
                    *self.error.borrow_mut() = Some(e.to_string());
                    self.finished = true;
                }
            }
        }
        self.ready.pop_front()
    }
}

/// Either kind of capture, as one sample stream; a read error ends the
/// stream and is kept in the shared `error` for the caller to report.
pub struct CaptureSamples(Inner);

enum Inner {
    Serial(Box<SerialSamples>),
    Can(Box<CanSamples>),
}

impl CaptureSamples {
    /// A serial capture, or with `can = Some((id_base, sample_rate_hz))` a
    /// candump log assembled per ICD section 2.
    pub fn open(
        path: &Path,
        can: Option<(u16, f64)>,
        error: std::rc::Rc<std::cell::RefCell<Option<String>>>,
    ) -> Result<Self, CaptureError> {
        Ok(match can {
            Some((id_base, rate)) => {
                CaptureSamples(Inner::Can(Box::new(CanSamples::open(path, id_base, rate, error)?)))
            }
            None => CaptureSamples(Inner::Serial(Box::new(SerialSamples {
                reader: SerialCaptureReader::open(path)?,
                error,
            }))),
        })
    }
}

impl Iterator for CaptureSamples {
    type Item = Sample;
    fn next(&mut self) -> Option<Sample> {
        match &mut self.0 {
            Inner::Serial(s) => s.next(),
            Inner::Can(s) => s.next(),
        }
    }
}
