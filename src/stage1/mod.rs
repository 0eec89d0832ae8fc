//! Stage 1: accelerometer multi-position calibration on the precise table.

mod config;

pub use config::Stage1Config;
