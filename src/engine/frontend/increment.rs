//! What leaves the front end: each [`NavIncrement`], the link's
//! [`FrontEndCounters`], and the [`FrontEndError`] of a config it cannot run.

use nalgebra::Vector3;

#[derive(Debug, thiserror::Error)]
pub enum FrontEndError {
    #[error("filter.nav_rate_hz = {nav_hz} does not divide imu.sample_rate_hz = {fs_hz} by a whole number: choose a rate such as {suggest_hz} Hz")]
    Decimation { nav_hz: f64, fs_hz: f64, suggest_hz: f64 },
    #[error("dither FIR: {0}")]
    Fir(String),
    #[error("the stage-1 accelerometer parameters are unusable ((I + dK + M) is singular or not finite): re-run stage 1 for this unit")]
    AccelComp,
}

/// One navigation increment (contract: CONTRACTS.md, engine front-end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavIncrement {
    /// IMU time (unwrapped, s) at the end of the interval, FIR delay removed.
    pub t_s: f64,
    pub dt_s: f64,
    /// Measured angle increment over `dt_s`, body axes (nominal pulse weights).
    pub dtheta_rad: Vector3<f64>,
    /// Measured velocity increment of specific force over `dt_s`, body axes
    /// (stage-1 compensation applied when given).
    pub dv_m_s: Vector3<f64>,
    pub still: bool,
    /// Samples lost (and bridged, or skipped by a gap) just before this increment.
    pub lost_samples: u32,
    /// A gap too long to bridge preceded this increment: re-align.
    pub gap: bool,
    /// Every sample in the interval had the three gyro-valid bits set.
    pub gyro_valid: bool,
    /// Variance of the angle (rad^2, body axes) and velocity ((m/s)^2) that
    /// the bridged samples before this increment may be wrong by.
    pub lost_dtheta_var_rad2: Vector3<f64>,
    pub lost_dv_var_m2_s2: Vector3<f64>,
}

/// What the front-end has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrontEndCounters {
    pub samples: u64,
    pub increments: u64,
    pub lost_samples: u64,
    pub bridged_samples: u64,
    /// Gaps too long to bridge (each ends a segment).
    pub gaps: u64,
    pub duplicates: u64,
    /// `t_us` steps that disagree with `seq` (seq was trusted).
    pub clock_jumps: u64,
    /// Samples dropped because their status marked a required channel invalid.
    pub invalid_samples: u64,
    /// Samples dropped because their counts exceed what the unit can report.
    pub implausible_samples: u64,
}
