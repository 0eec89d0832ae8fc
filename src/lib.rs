//! The IMU calibration station: library half of the `station` binary.
//!
//! Layout: `config` (station.toml), `path` (the path as data), `engine`
//! (pure calibration engine), `result` (the ICD result file). Drivers and
//! the simulator are in the `station-drivers` crate.

pub mod cli;
pub mod config;
pub mod control;
pub mod daemon;
pub mod engine;
pub mod export;
pub mod logging;
pub mod path;
pub mod replay;
pub mod report;
pub mod result;
pub mod simrun;
pub mod stage1;
pub mod store;

pub use station_drivers as drivers;
