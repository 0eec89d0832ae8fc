//! One inertial sample as the unit reports it, and its status bits.

/// One inertial sample as the unit reports it (docs/icd.md section 1), before any
/// scaling. Pulse counts are exact integers of the unit's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sample {
    /// Sample counter, +1 per sample, wraps at 65536. CAN sources unwrap
    /// their 8-bit counter into this one.
    pub seq: u16,
    /// IMU clock at the end of the sample interval, microseconds, wraps.
    pub t_us: u32,
    /// RLG pulses counted during the interval (dither motion included on serial).
    pub gyro_counts: [i32; 3],
    /// Accelerometer I/F pulses counted during the interval.
    pub accel_counts: [i32; 3],
    /// IMU temperature, 0.01 degC.
    pub temp_centi_c: i16,
    /// Status flags, see [`status`].
    pub status: u16,
}

/// Status bits of [`Sample::status`] (docs/icd.md section 1).
pub mod status {
    pub const GYRO_X_VALID: u16 = 1 << 0;
    pub const GYRO_Y_VALID: u16 = 1 << 1;
    pub const GYRO_Z_VALID: u16 = 1 << 2;
    pub const ACCEL_X_VALID: u16 = 1 << 3;
    pub const ACCEL_Y_VALID: u16 = 1 << 4;
    pub const ACCEL_Z_VALID: u16 = 1 << 5;
    pub const DITHER_ON: u16 = 1 << 6;
    pub const OVERRUN: u16 = 1 << 7;
    pub const BIT_FAILED: u16 = 1 << 8;
    pub const GYROS_VALID: u16 = GYRO_X_VALID | GYRO_Y_VALID | GYRO_Z_VALID;
    pub const ACCELS_VALID: u16 = ACCEL_X_VALID | ACCEL_Y_VALID | ACCEL_Z_VALID;
    /// What a healthy unit with gyros running reports.
    pub const NOMINAL: u16 = GYROS_VALID | ACCELS_VALID | DITHER_ON;
}
