//! Coarse alignment from gravity and Earth rate over a still dwell (analytic
//! gyrocompassing). What it leaves (level ~ accel bias / g, heading ~ east
//! gyro bias / (W cos L)) is the filter's `phi` to absorb.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Sums the compensated increments of a still dwell.
#[derive(Debug, Clone, Default)]
pub struct CoarseAlign {
    sum_dtheta_rad: Vector3<f64>,
    sum_dv_m_s: Vector3<f64>,
    pub duration_s: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AlignError {
    #[error("coarse alignment: the dwell shows no gravity (|f| = {0:.3} m/s^2); is the accelerometer data valid?")]
    NoGravity(f64),
    #[error("coarse alignment: Earth rate is parallel to gravity in the data (at a pole, or gyros not running)")]
    NoHeading,
}

impl CoarseAlign {
    pub fn add(&mut self, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>, dt_s: f64) {
        self.sum_dtheta_rad += dtheta_rad;
        self.sum_dv_m_s += dv_m_s;
        self.duration_s += dt_s;
    }

    /// `C_b^n` (ENU) from the mean specific force (up) and mean rate (Earth
    /// rate: up x east points north).
    pub fn solve(&self) -> Result<UnitQuaternion<f64>, AlignError> {
        let t = self.duration_s.max(1e-9);
        let f = self.sum_dv_m_s / t;
        let w = self.sum_dtheta_rad / t;
        if f.norm().is_nan() || f.norm() <= 1.0 {
            return Err(AlignError::NoGravity(f.norm()));
        }
        let up = f.normalize();
        let east = w.cross(&f);
        if east.norm().is_nan() || east.norm() <= 1e-3 * w.norm() * f.norm() || w.norm() <= 0.0 {
            return Err(AlignError::NoHeading);
        }
        let east = east.normalize();
        let north = up.cross(&east);
        // Rows of C_b^n are the n axes expressed in b.
        let c = Matrix3::from_rows(&[east.transpose(), north.transpose(), up.transpose()]);
        Ok(UnitQuaternion::from_matrix(&c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::earth::Earth;
    use crate::engine::SiteConfig;

    #[test]
    fn recovers_an_arbitrary_attitude_from_perfect_data() {
        let earth = Earth::new(&SiteConfig::default());
        let truth = UnitQuaternion::from_euler_angles(0.4, -1.2, 2.5);
        let c_nb = truth.inverse();
        let mut a = CoarseAlign::default();
        for _ in 0..100 {
            a.add(&(c_nb * earth.wie_n * 0.01), &(c_nb * (-earth.g_n) * 0.01), 0.01);
        }
        let q = a.solve().unwrap();
        assert!((q.inverse() * truth).angle() < 1e-9);
        assert!(CoarseAlign::default().solve().is_err());
    }
}
