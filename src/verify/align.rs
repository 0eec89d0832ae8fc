//! Alignment of a still unit on its absorbers: the engine's analytic coarse
//! alignment ([`CoarseAlign`]: level from the mean specific force, heading
//! by gyrocompassing the mean rate), with the mean rate taken so that the
//! absorbers' bounded angular vibration does not enter it.
//!
//! The plain mean rate is (angle at the end - angle at the start) / T: the
//! vibration angle at the two ends (2 arcsec rms on the default unit) is in
//! it, 2.8 arcsec / 600 s = 0.005 deg/h, a heading error of 0.02 deg and
//! 0.2 nmi/h of drift. Here the cumulative angle is averaged over a window
//! of `window_s` at each end first (the vibration averages out, the random
//! walk does not), and the rate is the difference of the two averages over
//! the time between their centres. The same vibration is in the attitude at
//! the end of the alignment, where navigation starts: the body is turned
//! from its mean orientation by the angle gained since the last window's
//! centre, less the Earth rate over that time; that turn is applied to the
//! mean attitude (else 2 arcsec of tilt rings the Schuler loop at 120 m).

use nalgebra::{UnitQuaternion, Vector3};

use crate::engine::align::{AlignError, CoarseAlign};

#[derive(Debug, Clone, Default)]
struct Window {
    n: f64,
    sum_theta: Vector3<f64>,
    sum_t: f64,
}

impl Window {
    fn add(&mut self, theta: &Vector3<f64>, t: f64) {
        self.n += 1.0;
        self.sum_theta += theta;
        self.sum_t += t;
    }

    fn mean(&self) -> (Vector3<f64>, f64) {
        (self.sum_theta / self.n, self.sum_t / self.n)
    }
}

/// Sums a still stretch of compensated increments lasting `align_s`.
#[derive(Debug, Clone)]
pub struct StillAlign {
    align_s: f64,
    window_s: f64,
    theta_rad: Vector3<f64>,
    sum_dv_m_s: Vector3<f64>,
    pub duration_s: f64,
    first: Window,
    last: Window,
}

impl StillAlign {
    /// `window_s` well under half of `align_s` (the config check holds it).
    pub fn new(align_s: f64, window_s: f64) -> Self {
        Self {
            align_s,
            window_s: window_s.min(align_s / 4.0),
            theta_rad: Vector3::zeros(),
            sum_dv_m_s: Vector3::zeros(),
            duration_s: 0.0,
            first: Window::default(),
            last: Window::default(),
        }
    }

    pub fn add(&mut self, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>, dt_s: f64) {
        self.theta_rad += dtheta_rad;
        self.sum_dv_m_s += dv_m_s;
        self.duration_s += dt_s;
        let t = self.duration_s;
        if t <= self.window_s + 1e-9 {
            self.first.add(&self.theta_rad, t);
        }
        if t > self.align_s - self.window_s + 1e-9 {
            self.last.add(&self.theta_rad, t);
        }
    }

    pub fn done(&self) -> bool {
        self.duration_s + 1e-9 >= self.align_s
    }

    /// `C_b^n` (ENU) at the last increment added, and the mean rate (rad/s, body).
    pub fn solve(&self) -> Result<(UnitQuaternion<f64>, Vector3<f64>), AlignError> {
        if self.first.n == 0.0 || self.last.n == 0.0 {
            return Err(AlignError::NoHeading);
        }
        let (th0, t0) = self.first.mean();
        let (th1, t1) = self.last.mean();
        let rate = (th1 - th0) / (t1 - t0);
        let mut a = CoarseAlign::default();
        a.add(&(rate * self.duration_s), &self.sum_dv_m_s, self.duration_s);
        let q_mean = a.solve()?;
        // The turn from the mean orientation at the end (small, body axes).
        let turn = self.theta_rad - th1 - rate * (self.duration_s - t1);
        Ok((q_mean * UnitQuaternion::from_scaled_axis(turn), rate))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::nav::static_increments;

    /// A still unit whose angle vibrates by 2 arcsec at 35.1 Hz about all three
    /// axes (out of phase): the windowed rate gives the heading within
    /// 0.001 deg, the end-to-end mean would be off by several times that, and
    /// the end attitude carries the vibration's turn.
    #[test]
    fn bounded_vibration_leaves_neither_heading_nor_tilt() {
        let lat = 0.4925;
        let truth = UnitQuaternion::from_euler_angles(0.002, -0.001, 0.8);
        let dt = 0.005;
        let (dth, dv) = static_increments(&truth, lat, 50.0, None, dt);
        let amp = 2.0 / 206_265.0;
        let vib = |t: f64| {
            let w = 2.0 * std::f64::consts::PI * 35.123;
            // Ends at a phase where the angle is far from its mean.
            Vector3::new((w * t + 0.3).sin(), (w * t + 1.9).sin(), (w * t + 0.7).cos()) * amp
        };
        let align_s = 600.0;
        let mut a = StillAlign::new(align_s, 1.0);
        let mut plain = CoarseAlign::default();
        let n = (align_s / dt).round() as usize;
        let t_end = n as f64 * dt + 0.0021; // not a whole number of cycles
        for k in 0..n {
            let (ta, tb) = (t_end - (n - k) as f64 * dt, t_end - (n - k - 1) as f64 * dt);
            let d = dth + vib(tb) - vib(ta);
            a.add(&d, &dv, dt);
            plain.add(&d, &dv, dt);
        }
        assert!(a.done());
        let (q, _) = a.solve().unwrap();
        let truth_end = truth * UnitQuaternion::from_scaled_axis(vib(t_end));
        let heading_err = |q: &UnitQuaternion<f64>, t: &UnitQuaternion<f64>| {
            let (h, _, _) = crate::verify::attitude_deg(q);
            let (ht, _, _) = crate::verify::attitude_deg(t);
            (h - ht).abs()
        };
        // The end attitude, vibration included: within 0.1 arcsec of tilt.
        let err = (truth_end.inverse() * q).scaled_axis();
        assert!(err.x.abs() < 0.5e-6 && err.y.abs() < 0.5e-6, "tilt error {err:?} rad");
        assert!(heading_err(&q, &truth_end) < 0.001, "heading off by {} deg", heading_err(&q, &truth_end));
        let plain_err = heading_err(&plain.solve().unwrap(), &truth);
        assert!(plain_err > 0.003, "the plain mean should show the vibration: {plain_err} deg");
    }
}
