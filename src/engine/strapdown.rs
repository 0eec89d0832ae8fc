//! Strapdown navigation on a fixed base: quaternion attitude `C_b^n` with a
//! coning correction from consecutive increments, ENU velocity with Earth
//! rate (Coriolis) and the gravity model. Position is held: the base does not
//! translate, so the computed velocity is the velocity error.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::earth::Earth;

#[derive(Debug, Clone)]
pub struct Strapdown {
    /// Attitude body -> navigation (ENU).
    pub q_bn: UnitQuaternion<f64>,
    pub v_n_m_s: Vector3<f64>,
    prev_dtheta: Vector3<f64>,
    prev_dv: Vector3<f64>,
    has_prev: bool,
    wie_n: Vector3<f64>,
    g_n: Vector3<f64>,
    steps: u32,
}

/// What one update used: the attitude at mid-interval and the increments,
/// for the filter's transition matrix.
#[derive(Debug, Clone, Copy)]
pub struct StepInfo {
    pub c_bn_mid: Matrix3<f64>,
}

impl Strapdown {
    pub fn new(earth: &Earth, q_bn: UnitQuaternion<f64>) -> Self {
        Self {
            q_bn,
            v_n_m_s: Vector3::zeros(),
            prev_dtheta: Vector3::zeros(),
            prev_dv: Vector3::zeros(),
            has_prev: false,
            wie_n: earth.wie_n,
            g_n: earth.g_n,
            steps: 0,
        }
    }

    pub fn c_bn(&self) -> Matrix3<f64> {
        *self.q_bn.to_rotation_matrix().matrix()
    }

    /// Forget the previous increment (after a gap: no coning across it).
    pub fn break_history(&mut self) {
        self.has_prev = false;
    }

    /// Advance by one interval: `dtheta_rad` and `dv_m_s` are the compensated
    /// body increments over `dt_s`.
    pub fn update(&mut self, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>, dt_s: f64) -> StepInfo {
        let (pdth, pdv) =
            if self.has_prev { (self.prev_dtheta, self.prev_dv) } else { (Vector3::zeros(), Vector3::zeros()) };
        let (phi_b, dv_b) = coning_sculling(dtheta_rad, dv_m_s, &pdth, &pdv);
        let zeta_n = self.wie_n * dt_s;
        let c_prev = self.c_bn();
        // Specific force into n at mid-interval of the n-frame rotation.
        let dv_n = c_prev * dv_b - 0.5 * zeta_n.cross(&(c_prev * dv_b));
        let coriolis = 2.0 * self.wie_n.cross(&self.v_n_m_s);
        self.v_n_m_s += dv_n + (self.g_n - coriolis) * dt_s;
        // C(k) = Rot(-w_ie dt) C(k-1) Rot(phi_b): n turns with the Earth.
        self.q_bn = UnitQuaternion::from_scaled_axis(-zeta_n) * self.q_bn * UnitQuaternion::from_scaled_axis(phi_b);
        self.steps += 1;
        if self.steps.is_multiple_of(1024) {
            self.q_bn.renormalize();
        }
        self.prev_dtheta = *dtheta_rad;
        self.prev_dv = *dv_m_s;
        self.has_prev = true;
        let half = UnitQuaternion::from_scaled_axis(0.5 * phi_b);
        StepInfo { c_bn_mid: c_prev * half.to_rotation_matrix().matrix() }
    }

    /// Closed-loop attitude feedback: with `C_computed = (I - [phi x]) C_true`,
    /// the truth is `C_true = Rot(phi) C_computed` to first order.
    pub fn correct_attitude(&mut self, phi_n_rad: &Vector3<f64>) {
        self.q_bn = UnitQuaternion::from_scaled_axis(*phi_n_rad) * self.q_bn;
    }

    /// Closed-loop velocity feedback: `dV = V_computed - V_true`.
    pub fn correct_velocity(&mut self, dv_n_m_s: &Vector3<f64>) {
        self.v_n_m_s -= dv_n_m_s;
    }
}

/// The body rotation vector and velocity increment of one interval from
/// two-sample coning and sculling (previous + current increments). Shared
/// by the engine's strapdown and `station verify`'s navigator.
pub fn coning_sculling(
    dtheta_rad: &Vector3<f64>,
    dv_m_s: &Vector3<f64>,
    prev_dtheta_rad: &Vector3<f64>,
    prev_dv_m_s: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let (pdth, pdv) = (prev_dtheta_rad, prev_dv_m_s);
    // Two-sample coning (previous + current increment, Savage's form).
    let phi_b = dtheta_rad + pdth.cross(dtheta_rad) / 12.0;
    // Rotation and sculling compensation of the velocity increment.
    // The third-order term keeps a steadily turning unit's velocity exact
    // to O(dt^4) (without it, a 360 deg turn at 20 deg/s leaves ~1e-4 m/s).
    let dv_b = dv_m_s
        + 0.5 * dtheta_rad.cross(dv_m_s)
        + (pdth.cross(dv_m_s) + pdv.cross(dtheta_rad)) / 12.0
        + dtheta_rad.cross(&dtheta_rad.cross(dv_m_s)) / 6.0;
    (phi_b, dv_b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::SiteConfig;

    /// A unit turning at a constant rate relative to the Earth on a still
    /// base: increments integrated finely from the known motion keep the
    /// velocity at zero and the attitude on the analytic one.
    #[test]
    fn exact_increments_of_a_turning_unit_keep_velocity_zero() {
        let earth = Earth::new(&SiteConfig::default());
        let dt = 0.005;
        let rate = Vector3::new(0.2, -0.3, 0.25);
        let c0 = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
        let truth = |t: f64| c0 * UnitQuaternion::from_scaled_axis(rate * t);
        let mut sd = Strapdown::new(&earth, c0);
        let sub = 64;
        let h = dt / sub as f64;
        let n = 4000;
        for k in 0..n {
            let t0 = k as f64 * dt;
            let (mut dth, mut dv) = (Vector3::zeros(), Vector3::zeros());
            for j in 0..sub {
                let t = t0 + (j as f64 + 0.5) * h;
                let c_nb = truth(t).inverse();
                dth += (rate + c_nb * earth.wie_n) * h;
                dv += (c_nb * (-earth.g_n)) * h;
            }
            sd.update(&dth, &dv, dt);
        }
        let t_end = n as f64 * dt;
        let err = (truth(t_end).inverse() * sd.q_bn).scaled_axis().norm();
        assert!(err < 1e-7, "attitude error {err} rad");
        assert!(sd.v_n_m_s.norm() < 1e-5, "velocity {:?}", sd.v_n_m_s);
    }

    #[test]
    fn corrections_follow_the_error_convention() {
        let earth = Earth::new(&SiteConfig::default());
        let truth = UnitQuaternion::from_euler_angles(0.3, 0.1, -1.0);
        let phi = Vector3::new(1e-4, -2e-4, 3e-4);
        // C_computed = (I - [phi x]) C_true
        let c_comp = (Matrix3::identity() - phi.cross_matrix()) * truth.to_rotation_matrix().matrix();
        let mut sd = Strapdown::new(&earth, UnitQuaternion::from_matrix(&c_comp));
        sd.correct_attitude(&phi);
        assert!((truth.inverse() * sd.q_bn).angle() < 1e-7);
        sd.v_n_m_s = Vector3::new(1.0, 2.0, 3.0);
        sd.correct_velocity(&Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(sd.v_n_m_s, Vector3::zeros());
    }
}
