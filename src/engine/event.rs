//! What the engine tells its user: its [`Event`]s, and the [`EngineError`]
//! that ends a run.

use super::check::ConfigIssue;
use super::frontend;
use crate::result::CalibrationResult;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("engine config: {}", .0.iter().map(|i| i.to_string()).collect::<Vec<_>>().join("; "))]
    Config(Vec<ConfigIssue>),
    #[error("engine config: {0}")]
    FrontEnd(#[from] frontend::FrontEndError),
    #[error("the data never held still long enough to align ({0:.1} s of increments seen): a calibration needs a still dwell of at least filter.min_align_s at the start")]
    NeverAligned(f64),
    #[error("no samples: the capture is empty or holds no valid IMU frames")]
    NoData,
    #[error("reading samples for pass {pass}: {message}")]
    Source { pass: u32, message: String },
    #[error("the applied stage-1 record's {0} sigma is {1}, not a finite number >= 0: stage 2 needs the record's uncertainty; run stage 1 again (or move the record aside)")]
    Stage1Sigma(&'static str, f64),
}

/// What the engine tells its user (daemon, replay, tests), in IMU time.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The stillness verdict changed.
    Stillness {
        t_s: f64,
        still: bool,
    },
    /// Coarse alignment finished; the attitude it found.
    Aligned {
        t_s: f64,
        duration_s: f64,
        up_body: [f64; 3],
        roll_deg: f64,
        pitch_deg: f64,
        yaw_deg: f64,
    },
    /// A new path step was found in the data (back-dated to the start of the
    /// motion that led to it); `index` is 0-based.
    StepBoundary {
        t_s: f64,
        index: usize,
    },
    Progress {
        t_s: f64,
        samples: u64,
        lost_samples: u64,
    },
    /// The current estimate with 1-sigma, about once per second of IMU time.
    Estimate {
        t_s: f64,
        estimate: Box<CalibrationResult>,
    },
    Warning {
        t_s: f64,
        message: String,
    },
}
