//! The signal front-end: raw pulse counts in, dither-free navigation
//! increments out.
//!
//! Per sample: the six integer counts go into a delay line. Every `D` samples
//! (`D = imu.sample_rate_hz / filter.nav_rate_hz`) one output increment is
//! the dot product of the last `L` counts with the combined filter
//! `c = h * ones(D)` (FIR, then sum over the decimation interval), all in
//! i64 on integer taps that sum to exactly `2^shift`: no rounding at all
//! until the final scaling to radians and m/s, so angle is conserved exactly
//! (every input count leaves through the outputs with total weight 1).
//! The same taps on all six channels give the same delay everywhere.
//! With dither stripping off (CAN: the unit strips it), `c = ones(D)`: a sum.
//!
//! Stage-1 accelerometer compensation is linear plus a bias, and the filter
//! has unity DC gain, so it is applied to the output increments:
//! `dv = (I + dKa + Ma)^-1 (dv_meas - bias dt)`.
//!
//! Lost samples: a seq gap (cross-checked against `t_us`) of up to
//! `filter.max_bridge_samples` is bridged from the data ([`bridge`]): the
//! gap is held open until the samples after it arrive, a local model of the
//! motion (and of each gyro's dither) is fitted to both sides, and the
//! missing counts are its prediction, in whole counts through the FIR and
//! the fraction of a count beyond them added to the next increment (so the
//! total carried on is the unrounded prediction). The bridge's own
//! uncertainty (from the fit's residual scatter) leaves with the increment
//! that carries the gap (`lost_dtheta_var_rad2`, `lost_dv_var_m2_s2`): the
//! filter adds it to its attitude and velocity error, so a lost frame costs
//! information, never correctness. A longer gap, or one the data cannot
//! bridge, ends the segment: the filter is flushed (zero-padded so no
//! received angle is lost), reset, and the next increment carries
//! `gap = true` so the navigation restarts.
//!
//! Every other way a sample can be missing or wrong takes the same road: a
//! sample whose status marks a required channel invalid, or whose counts no
//! unit can produce (`imu.gyro_range_deg_s`, `imu.accel_range_m_s2`), is
//! dropped and bridged like a lost one; a repeated `seq` is dropped; `t_us`
//! stepping backwards is a clock fault (seq is trusted), never a wrap.
//!
//! Start-up: the delay line starts at zero, so the first `L / D` increments
//! of a segment are a filter transient; they fall in the stillness
//! detector's first sub-window and are never called still.

pub mod bridge;
mod fir;
mod front_end;
mod increment;
mod still;

pub use fir::{min_rejection_db, response, Fir};
pub use front_end::FrontEnd;
pub use increment::{FrontEndCounters, FrontEndError, NavIncrement};
pub use still::StillnessDetector;
