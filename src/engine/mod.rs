//! The calibration engine: pure, synchronous, deterministic.
//! Samples in, events out. No tokio, no I/O, no wall clock.
//!
//! Pipeline: front-end (pulses -> dither-stripped, decimated increments with
//! a stillness verdict) -> [`nav::NavCore`] (coarse alignment, strapdown,
//! 21-state Kalman filter with zero-velocity updates while still, closed-loop
//! feedback) -> events and the result (docs/icd.md section 5).

pub mod align;
mod calibration;
pub mod check;
mod config;
mod covariance;
pub mod earth;
mod event;
pub mod filter;
pub mod frontend;
pub mod nav;
mod result_build;
pub mod strapdown;
pub mod units;

pub use calibration::{
    calibrate, calibrate_increments, data_sheet_consider_var, run_front_end, stage1_consider_sigmas,
    stage1_to_extended_var, Engine, EngineCore, FrontEndBlock, FrontEndEnd,
};
pub use config::{EngineConfig, FilterConfig, FilterModel, ImuConfig, NoiseSource, SiteConfig};
pub use covariance::{CovariancePass, Prediction};
pub use event::{EngineError, Event};
pub use filter::model::Params;
pub use result_build::{observability, observability_of, ObservabilityRow};
