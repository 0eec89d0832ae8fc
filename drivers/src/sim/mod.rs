//! The simulated station: truth physics, the IMU on shock absorbers, the
//! rate table. Written independently of the engine's navigation code.

mod config;

pub use config::SimConfig;
