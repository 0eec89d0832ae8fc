//! The navigation acceptance test (`station verify`), pure and synchronous:
//! a static capture in, through the engine's own front-end (dither removed,
//! gaps bridged, stillness decided as for a calibration), the compensation
//! file applied to every increment as the unit's navigation computer
//! applies it; then
//!
//! 1. alignment ([`align`]): the first `verify.align_s` of unbroken
//!    stillness, averaged (analytic coarse alignment: level from the mean
//!    specific force, heading by gyrocompassing the mean rate, taken past
//!    the absorbers' bounded vibration);
//! 2. free-inertial navigation ([`nav`]) over the rest of the capture;
//! 3. the position error (the unit never moved, so the error is the
//!    computed position), its drift rate, CEP and the velocity error;
//! 4. with a compensation, the prediction ([`predict`]): the drift that a
//!    unit with the residual errors the file's sigmas state should show.
//!
//! Definitions (docs/verify.md):
//! - drift rate, nmi/h: the least-squares slope, through the origin, of the
//!   radial (horizontal) position error against time since the end of the
//!   alignment; less sensitive to where the Schuler oscillation stands at
//!   the end than the final error / duration;
//! - CEP, m: the median radial error over the navigation (the radius the
//!   unit stays within half of the time);
//! - velocity error: the horizontal speed the static unit computes.

pub mod align;
pub mod config;
mod metrics;
pub mod nav;
pub mod plot;
pub mod predict;
pub mod station;
mod verifier;

pub use config::{VerifyConfig, MIN_NAVIGATE_S};
pub use metrics::{metrics, ErrorPoint, Metrics, NMI_M};
pub use verifier::{
    attitude_deg, verify_samples, Prediction, Verification, Verifier, VerifyError, SAMPLE_EVERY_S, VERIFY_SCHEMA,
};
