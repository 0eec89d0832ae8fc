//! The stage-2 Kalman filter: the error model and the filter mechanics.

pub mod kalman;
pub mod model;
