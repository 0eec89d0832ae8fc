//! Free-inertial navigation in the local-level ENU frame with latitude and
//! longitude moving: Earth rate, transport rate, Coriolis and WGS-84 normal
//! gravity at the computed latitude. Nothing aids it, so the horizontal
//! errors show the Schuler loop (84.4 min) and the gyro errors' linear
//! growth. The vertical channel is unstable without aiding (its errors
//! double every ~10 min); it is held at the site height with zero vertical
//! velocity, as a level-only (baro-held) navigator does: the drift rate of
//! the literature is horizontal.
//!
//! The formulas follow the engine's fixed-base strapdown (src/engine/strapdown.rs)
//! with the navigation frame's rotation `w_in = w_ie + w_en` in place of `w_ie`.

use nalgebra::{UnitQuaternion, Vector3};

use crate::engine::earth::{normal_gravity_m_s2, radii_m, EARTH_RATE_RAD_S};

#[derive(Debug, Clone)]
pub struct FreeInertial {
    /// Attitude body -> navigation (ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// ENU velocity relative to the Earth, m/s.
    pub v_n_m_s: Vector3<f64>,
    pub latitude_rad: f64,
    pub longitude_rad: f64,
    pub height_m: f64,
    /// Measured gravity overrides the model (scaled with latitude like it).
    gravity_scale: f64,
    prev_dtheta: Vector3<f64>,
    prev_dv: Vector3<f64>,
    has_prev: bool,
    steps: u64,
}

impl FreeInertial {
    /// Starts at rest at `latitude_rad`, longitude 0, `height_m`; `gravity_m_s2`
    /// (a measured value at the start) replaces normal gravity when given.
    pub fn new(q_bn: UnitQuaternion<f64>, latitude_rad: f64, height_m: f64, gravity_m_s2: Option<f64>) -> Self {
        let g0 = normal_gravity_m_s2(latitude_rad, height_m);
        Self {
            q_bn,
            v_n_m_s: Vector3::zeros(),
            latitude_rad,
            longitude_rad: 0.0,
            height_m,
            gravity_scale: gravity_m_s2.map_or(1.0, |g| g / g0),
            prev_dtheta: Vector3::zeros(),
            prev_dv: Vector3::zeros(),
            has_prev: false,
            steps: 0,
        }
    }

    /// Earth rate in n at the computed latitude.
    pub fn w_ie_n(&self) -> Vector3<f64> {
        let l = self.latitude_rad;
        Vector3::new(0.0, EARTH_RATE_RAD_S * l.cos(), EARTH_RATE_RAD_S * l.sin())
    }

    /// Transport rate: the turn of the local-level frame as it moves over the Earth.
    pub fn w_en_n(&self) -> Vector3<f64> {
        let (rm, rn) = radii_m(self.latitude_rad);
        let (ve, vn) = (self.v_n_m_s[0], self.v_n_m_s[1]);
        let (rm, rn) = (rm + self.height_m, rn + self.height_m);
        Vector3::new(-vn / rm, ve / rn, ve * self.latitude_rad.tan() / rn)
    }

    /// Advance by one interval of compensated body increments.
    pub fn update(&mut self, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>, dt_s: f64) {
        let (pdth, pdv) =
            if self.has_prev { (self.prev_dtheta, self.prev_dv) } else { (Vector3::zeros(), Vector3::zeros()) };
        // Two-sample coning and sculling: the engine's strapdown's own.
        let (phi_b, dv_b) = crate::engine::strapdown::coning_sculling(dtheta_rad, dv_m_s, &pdth, &pdv);
        let w_ie = self.w_ie_n();
        let w_en = self.w_en_n();
        let zeta_n = (w_ie + w_en) * dt_s;
        let c_prev = self.q_bn.to_rotation_matrix();
        let dv_n = c_prev * dv_b - 0.5 * zeta_n.cross(&(c_prev * dv_b));
        let g = self.gravity_scale * normal_gravity_m_s2(self.latitude_rad, self.height_m);
        let g_n = Vector3::new(0.0, 0.0, -g);
        let coriolis = (2.0 * w_ie + w_en).cross(&self.v_n_m_s);
        let v_prev = self.v_n_m_s;
        let mut v = v_prev + dv_n + (g_n - coriolis) * dt_s;
        // Vertical channel held (see the module doc).
        v[2] = 0.0;
        self.v_n_m_s = v;
        // Position by the trapezoid of the velocity.
        let (rm, rn) = radii_m(self.latitude_rad);
        let v_mid = 0.5 * (v_prev + v);
        self.latitude_rad += v_mid[1] / (rm + self.height_m) * dt_s;
        self.longitude_rad += v_mid[0] / ((rn + self.height_m) * self.latitude_rad.cos()) * dt_s;
        // C(k) = Rot(-w_in dt) C(k-1) Rot(phi_b): n turns with the Earth and the motion.
        self.q_bn = UnitQuaternion::from_scaled_axis(-zeta_n) * self.q_bn * UnitQuaternion::from_scaled_axis(phi_b);
        self.steps += 1;
        if self.steps.is_multiple_of(1024) {
            self.q_bn.renormalize();
        }
        self.prev_dtheta = *dtheta_rad;
        self.prev_dv = *dv_m_s;
        self.has_prev = true;
    }

    /// Position error from `latitude0_rad`, longitude 0 (the start, which a
    /// static unit never leaves): (east, north) in metres.
    pub fn position_error_en_m(&self, latitude0_rad: f64) -> (f64, f64) {
        let (rm, rn) = radii_m(latitude0_rad);
        let north = (self.latitude_rad - latitude0_rad) * (rm + self.height_m);
        let east = self.longitude_rad * (rn + self.height_m) * latitude0_rad.cos();
        (east, north)
    }
}

/// The exact increments of a unit at rest on the Earth with attitude `q_bn`
/// over `dt_s`: Earth rate and the reaction to gravity (normal gravity, or
/// `gravity_m_s2`), in body axes.
pub fn static_increments(
    q_bn: &UnitQuaternion<f64>,
    latitude_rad: f64,
    height_m: f64,
    gravity_m_s2: Option<f64>,
    dt_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let w_ie = Vector3::new(0.0, EARTH_RATE_RAD_S * latitude_rad.cos(), EARTH_RATE_RAD_S * latitude_rad.sin());
    let g = gravity_m_s2.unwrap_or_else(|| normal_gravity_m_s2(latitude_rad, height_m));
    let c_nb = q_bn.inverse();
    (c_nb * w_ie * dt_s, c_nb * Vector3::new(0.0, 0.0, g) * dt_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAT: f64 = 0.4925; // 28.22 deg
    const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

    /// (t, east, north, north velocity) every second.
    fn run(
        q: UnitQuaternion<f64>,
        nav_q: UnitQuaternion<f64>,
        gyro_bias_rad_s: Vector3<f64>,
        t_s: f64,
    ) -> Vec<(f64, f64, f64, f64)> {
        let dt = 1.0;
        let (dth, dv) = static_increments(&q, LAT, 50.0, None, dt);
        let mut nav = FreeInertial::new(nav_q, LAT, 50.0, None);
        let mut out = Vec::new();
        for k in 0..(t_s / dt) as usize {
            nav.update(&(dth + gyro_bias_rad_s * dt), &dv, dt);
            let (e, n) = nav.position_error_en_m(LAT);
            out.push(((k + 1) as f64 * dt, e, n, nav.v_n_m_s[1]));
        }
        out
    }

    #[test]
    fn exact_static_increments_stay_put() {
        let q = UnitQuaternion::from_euler_angles(0.01, -0.02, 1.1);
        let last = *run(q, q, Vector3::zeros(), 7200.0).last().unwrap();
        // 1 s steps over 2 h: millimetres of integration error.
        assert!(last.1.abs() < 0.01 && last.2.abs() < 0.01, "{last:?}");
    }

    /// A level tilt error: the position error oscillates at the Schuler period
    /// (84.4 min) with no growth; the north velocity crosses zero every half
    /// period (Earth rate turns the oscillation slowly, Foucault, but keeps
    /// its zeros).
    #[test]
    fn a_tilt_error_shows_the_schuler_oscillation() {
        let q = UnitQuaternion::identity();
        // Tilted 10 arcsec about east: the computed frame is off level.
        let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(10.0 / 206_265.0, 0.0, 0.0));
        let s = run(q, tilt * q, Vector3::zeros(), 6000.0);
        let north: Vec<f64> = s.iter().map(|p| p.2).collect();
        let peak = north.iter().cloned().fold(0.0f64, |a, b| a.max(b.abs()));
        let crossings: Vec<f64> = s.windows(2).filter(|w| w[0].3.signum() != w[1].3.signum()).map(|w| w[1].0).collect();
        let (rm, _) = radii_m(LAT);
        let period_s = 2.0 * std::f64::consts::PI * ((rm + 50.0) / normal_gravity_m_s2(LAT, 50.0)).sqrt();
        assert!(crossings.len() >= 2, "{crossings:?}");
        assert!((crossings[0] - period_s / 2.0).abs() < 30.0, "{crossings:?}, Schuler period {period_s} s");
        assert!((crossings[1] - period_s).abs() < 30.0, "{crossings:?}, Schuler period {period_s} s");
        // Amplitude: from 0 to 2 R tilt on the far side and back.
        assert!((peak / (2.0 * (rm + 50.0) * 10.0 / 206_265.0) - 1.0).abs() < 0.05, "peak {peak} m");
    }

    /// docs/conventions.md: ENU, rates right-handed. A gyro bias about north
    /// (the computed frame turning about north: east up, i.e. a tilt that
    /// reads gravity as an eastward acceleration) makes the unit run east,
    /// at R * bias on average: 0.01 deg/h is 0.6 nmi/h.
    #[test]
    fn a_north_gyro_bias_drifts_east_at_r_times_the_bias() {
        let q = UnitQuaternion::identity(); // body axes = ENU
        let s = run(q, q, Vector3::new(0.0, 0.01 * DEG_H, 0.0), 5063.0);
        let last = s.last().unwrap();
        // Over a whole Schuler period, R eps (t - sin(w t) / w) = R eps t.
        let expect = 6.37e6 * 0.01 * DEG_H * last.0;
        assert!(last.1 > 0.0 && (last.1 / expect - 1.0).abs() < 0.05, "east {} m, expected {expect}", last.1);
        // Earth rate couples a little of it into north within the hour.
        assert!(last.2.abs() < 0.2 * expect, "north {}", last.2);
    }
}
