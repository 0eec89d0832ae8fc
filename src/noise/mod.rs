//! Noise characterisation (IEEE Std 952 / 647 Allan variance), pure and
//! synchronous: navigation increments in (the engine front-end's, dither
//! removed and stillness decided as for a calibration), noise terms out.
//!
//! - [`StillStretches`] keeps the still stretches of a record (each ended by
//!   motion, a gap or invalid gyros; `noise.settle_s` dropped at its start,
//!   stretches shorter than `noise.min_stretch_s` ignored), as the
//!   cumulative angle and velocity per axis: sampled every
//!   [`PLAIN_TAU0_S`] (the plain Allan deviation) and averaged over
//!   windows of `noise.angle_average_s` (the averaged one).
//! - [`allan`]: the overlapping Allan variance, pooled over stretches
//!   without bridging between them.
//! - [`fit`]: the multi-term fit (bounded angle noise, random walk, bias
//!   instability, rate random walk) on the averaged curve, where the
//!   absorbers' bounded vibration no longer hides the random walk.
//! - [`bootstrap`]: the terms' confidence intervals.
//! - [`plot`]: the log-log SVG per triad.
//!
//! Units: the gyro curves in deg/h, the accelerometer ones in ug (1e-6 of
//! standard gravity 9.80665 m/s^2), tau in s. Docs: docs/noise.md.

pub mod allan;
mod analysis;
pub mod bootstrap;
pub mod config;
pub mod dwell;
pub mod fit;
pub mod plot;

pub use analysis::{
    analyse_samples, AnalyseError, Estimate, NoiseAnalysis, NoiseError, NoiseRecorder, StillStretches, TriadNoise,
    MIN_CLUSTERS, PLAIN_TAU0_S,
};
pub use config::NoiseConfig;
pub use fit::is_positive;
