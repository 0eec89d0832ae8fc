//! The calibration engine: pure, synchronous, deterministic.
//! Samples in, events out. No tokio, no I/O, no wall clock.

mod config;
pub mod frontend;

pub use config::FilterConfig;
