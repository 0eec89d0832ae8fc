//! The world: Earth rotation, WGS-84 normal gravity, and rotation helpers.
//! Frames and signs follow docs/conventions.md: navigation frame ENU,
//! `C_b^n` maps body vectors to navigation.

use nalgebra::{Matrix3, Vector3};

/// WGS-84 Earth rotation rate, rad/s.
pub const EARTH_RATE_RAD_S: f64 = 7.292_115_146_7e-5;
/// One arcsecond in radians.
pub const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;
pub const DEG_RAD: f64 = std::f64::consts::PI / 180.0;
/// Standard gravity, for ug conversions only (not the site's gravity).
pub const G0_M_S2: f64 = 9.806_65;

/// WGS-84 normal gravity (docs/icd.md section 4): Somigliana with the second-order
/// height correction.
pub fn normal_gravity_m_s2(latitude_deg: f64, height_m: f64) -> f64 {
    const GE: f64 = 9.780_325_335_9;
    const K: f64 = 0.001_931_852_652_41;
    const E2: f64 = 0.006_694_379_990_13;
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;
    const M: f64 = 0.003_449_786_506_84;
    let s2 = (latitude_deg * DEG_RAD).sin().powi(2);
    let g0 = GE * (1.0 + K * s2) / (1.0 - E2 * s2).sqrt();
    let h = height_m;
    g0 * (1.0 - 2.0 * h / A * (1.0 + F + M - 2.0 * F * s2) + 3.0 * h * h / (A * A))
}

/// The site as the simulator sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    pub latitude_deg: f64,
    pub height_m: f64,
    pub gravity_m_s2: f64,
}

impl Site {
    /// `gravity_m_s2 = None` uses WGS-84 normal gravity.
    pub fn new(latitude_deg: f64, height_m: f64, gravity_m_s2: Option<f64>) -> Self {
        let g = gravity_m_s2.unwrap_or_else(|| normal_gravity_m_s2(latitude_deg, height_m));
        Self { latitude_deg, height_m, gravity_m_s2: g }
    }

    /// `w_ie^n = [0, W cos L, W sin L]` (ENU).
    pub fn earth_rate_n(&self) -> Vector3<f64> {
        let l = self.latitude_deg * DEG_RAD;
        Vector3::new(0.0, EARTH_RATE_RAD_S * l.cos(), EARTH_RATE_RAD_S * l.sin())
    }

    /// `g^n = [0, 0, -g]`.
    pub fn gravity_n(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -self.gravity_m_s2)
    }
}

pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation matrix of a rotation vector (Rodrigues, exact).
pub fn exp_so3(v: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = v.norm_squared();
    let k = skew(v);
    let (a, b) = if th2 < 1e-6 {
        // Series: the next terms are below 1e-18 relative here.
        (1.0 - th2 / 6.0 + th2 * th2 / 120.0, 0.5 - th2 / 24.0 + th2 * th2 / 720.0)
    } else {
        let th = th2.sqrt();
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    Matrix3::identity() + k * a + k * k * b
}

/// Rotation vector of a rotation matrix, accurate for small rotations and
/// valid up to (not including) pi.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let v = 0.5 * Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]);
    let s = v.norm();
    let c = 0.5 * (r.trace() - 1.0);
    if s < 1e-300 {
        return Vector3::zeros();
    }
    let th = s.atan2(c);
    v * (th / s)
}

/// Rotation about Up (the outer axis) by `a` rad.
pub fn rot_up(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation about North (the inner axis at zero) by `a` rad.
pub fn rot_north(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Re-orthonormalise a rotation matrix (rows), removing rounding drift.
pub fn orthonormalize(m: &Matrix3<f64>) -> Matrix3<f64> {
    let r0 = m.row(0).transpose().normalize();
    let r1 = m.row(1).transpose();
    let r1 = (r1 - r0 * r0.dot(&r1)).normalize();
    let r2 = r0.cross(&r1);
    Matrix3::from_rows(&[r0.transpose(), r1.transpose(), r2.transpose()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_gravity_matches_published_values() {
        // Somigliana at the equator and pole (WGS-84 defining values).
        assert!((normal_gravity_m_s2(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-10);
        assert!((normal_gravity_m_s2(90.0, 0.0) - 9.832_184_937_8).abs() < 1e-8);
        // Free-air gradient about 3.086e-6 /s^2.
        let d = normal_gravity_m_s2(45.0, 0.0) - normal_gravity_m_s2(45.0, 100.0);
        assert!((d - 3.086e-4).abs() < 2e-6, "{d}");
    }

    #[test]
    fn exp_log_round_trip() {
        for v in [Vector3::new(1e-9, -2e-9, 3e-10), Vector3::new(0.3, -1.2, 0.8), Vector3::new(1e-4, 0.0, 2e-4)] {
            let r = exp_so3(&v);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-15);
            assert!((log_so3(&r) - v).norm() < 1e-15 * (1.0 + v.norm()), "{v}");
        }
    }
}
