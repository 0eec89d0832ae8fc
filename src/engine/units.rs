//! Unit factors: multiply a value in the named unit to get SI.

pub const DEG: f64 = std::f64::consts::PI / 180.0;
pub const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;
/// deg/h in rad/s.
pub const DEG_H: f64 = DEG / 3600.0;
pub const PPM: f64 = 1e-6;
/// Standard gravity, for ug.
pub const G0_M_S2: f64 = 9.806_65;
pub const UG_M_S2: f64 = 1e-6 * G0_M_S2;

/// Decimals that show the sigma with two significant digits.
pub fn decimals_for(sigma: f64) -> usize {
    if !(sigma.is_finite() && sigma > 0.0) {
        return 6;
    }
    (1 - sigma.log10().floor() as i32).clamp(0, 10) as usize
}
