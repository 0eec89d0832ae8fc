//! Table geometry and axis motion profiles.
//!
//! `C_b^n = Rot(Up, outer) * Rot(North, inner) * C_0` (docs/conventions.md),
//! with `C_0` mapping `inner_axis_body` to North and `up_body_at_zero` to Up.
//! The simulated table adds its own repeatable attitude error on top.

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::world::{exp_so3, rot_north, rot_up, ARCSEC_RAD, DEG_RAD};

/// The unit body axis after the dominant axis of `u`, cyclically (x -> y -> z -> x).
pub fn next_body_axis(u: &Vector3<f64>) -> Vector3<f64> {
    let k = (0..3).max_by(|&a, &b| u[a].abs().total_cmp(&u[b].abs())).unwrap_or(2);
    let mut n = Vector3::zeros();
    n[(k + 1) % 3] = 1.0;
    n
}

/// The table as the station's `[table]` section describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct TableGeometry {
    /// 1 (outer only) or 2 (outer vertical, inner horizontal).
    pub axes: u8,
    pub inner_axis_body: [f64; 3],
    pub up_body_at_zero: [f64; 3],
    pub rate_limit_deg_s: f64,
    pub accel_limit_deg_s2: f64,
}

impl Default for TableGeometry {
    fn default() -> Self {
        Self {
            axes: 2,
            inner_axis_body: [std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2, 0.0],
            up_body_at_zero: [0.0, 0.0, 1.0],
            rate_limit_deg_s: 50.0,
            accel_limit_deg_s2: 20.0,
        }
    }
}

impl TableGeometry {
    /// The mount after a hand re-mount with body face `up_b` up and, when
    /// given, body axis `inner_b` along the table's inner axis (it must be
    /// perpendicular to `up_b`). Without one, the inner axis keeps its body
    /// direction when that is far from `up_b` (|a.u| < 0.5), else it is the
    /// next body axis after `up_b` (x -> y -> z -> x). The one re-mount rule
    /// of the simulator, the covariance planner and stage 1.
    pub fn remounted(&self, up_b: [f64; 3], inner_b: Option<[f64; 3]>) -> TableGeometry {
        let u = Vector3::from(up_b).normalize();
        let a = Vector3::from(self.inner_axis_body).normalize();
        let inner = match inner_b {
            Some(i) => Vector3::from(i).normalize(),
            None if a.dot(&u).abs() < 0.5 => a,
            None => next_body_axis(&u),
        };
        TableGeometry { inner_axis_body: inner.into(), up_body_at_zero: u.into(), ..self.clone() }
    }

    /// `C_0`: body to navigation at both angles zero. `up_body_at_zero` is
    /// made exactly perpendicular to the inner axis (Gram-Schmidt).
    pub fn c0(&self) -> Matrix3<f64> {
        let a = Vector3::from(self.inner_axis_body).normalize();
        let u = Vector3::from(self.up_body_at_zero);
        let u = (u - a * a.dot(&u)).normalize();
        let e = a.cross(&u);
        // Rows: the body directions that map to East, North, Up.
        Matrix3::from_rows(&[e.transpose(), a.transpose(), u.transpose()])
    }

    /// The nominal attitude at these axis angles (what the table reports).
    pub fn attitude(&self, c0: &Matrix3<f64>, inner_deg: f64, outer_deg: f64) -> Matrix3<f64> {
        rot_up(outer_deg * DEG_RAD) * rot_north(inner_deg * DEG_RAD) * c0
    }

    /// The same from the sines and cosines of the inner and outer angles.
    pub fn attitude_sin_cos(c0: &Matrix3<f64>, si: f64, ci: f64, so: f64, co: f64) -> Matrix3<f64> {
        let up = Matrix3::new(co, -so, 0.0, so, co, 0.0, 0.0, 0.0, 1.0);
        let north = Matrix3::new(ci, 0.0, si, 0.0, 1.0, 0.0, -si, 0.0, ci);
        up * (north * c0)
    }
}

/// Repeatable attitude error of a real table: a small rotation (navigation
/// frame) that is a smooth function of the axis angles (outer-axis wobble,
/// encoder and orthogonality errors), a few arcsec.
#[derive(Debug, Clone)]
pub struct TableError {
    /// `[component][harmonic]`: `a sin(k x + p)` stored as `(a cos p, a sin p)`,
    /// for the outer and the inner angle.
    outer: [[(f64, f64); 2]; 3],
    inner: [[(f64, f64); 2]; 3],
    constant: Vector3<f64>,
}

impl TableError {
    pub fn new(rms_arcsec: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7ab1_e5ee_d000_0001);
        // Five terms per component: a constant and two harmonics of each
        // axis; sine terms have mean square a^2/2.
        let a = rms_arcsec * ARCSEC_RAD / (1.0 + 4.0 * 0.5f64).sqrt();
        let mut draw = || {
            let (amp, p) = (a * rng.random_range(0.5..1.5), rng.random_range(0.0..std::f64::consts::TAU));
            (amp * p.cos(), amp * p.sin())
        };
        let mut outer = [[(0.0, 0.0); 2]; 3];
        let mut inner = [[(0.0, 0.0); 2]; 3];
        let mut constant = Vector3::zeros();
        for c in 0..3 {
            for h in 0..2 {
                outer[c][h] = draw();
                inner[c][h] = draw();
            }
            constant[c] = draw().0;
        }
        Self { outer, inner, constant }
    }

    /// The error rotation vector (navigation frame) at these angles, rad.
    pub fn at(&self, inner_deg: f64, outer_deg: f64) -> Vector3<f64> {
        let (si, ci) = (inner_deg * DEG_RAD).sin_cos();
        let (so, co) = (outer_deg * DEG_RAD).sin_cos();
        self.at_sin_cos(si, ci, so, co)
    }

    /// The same from the sines and cosines of the angles (the second
    /// harmonic by the double-angle formulas: no trigonometry here).
    pub fn at_sin_cos(&self, si: f64, ci: f64, so: f64, co: f64) -> Vector3<f64> {
        let harm = |s1: f64, c1: f64| [(s1, c1), (2.0 * s1 * c1, c1 * c1 - s1 * s1)];
        let (hi, ho) = (harm(si, ci), harm(so, co));
        let mut v = self.constant;
        for c in 0..3 {
            for h in 0..2 {
                v[c] += self.outer[c][h].0 * ho[h].0 + self.outer[c][h].1 * ho[h].1;
                v[c] += self.inner[c][h].0 * hi[h].0 + self.inner[c][h].1 * hi[h].1;
            }
        }
        v
    }

    /// True attitude: the error rotation applied to the nominal one.
    pub fn apply(&self, nominal: &Matrix3<f64>, inner_deg: f64, outer_deg: f64) -> Matrix3<f64> {
        exp_so3(&self.at(inner_deg, outer_deg)) * nominal
    }
}

/// One axis's motion from a start time: held, a profiled move (trapezoidal
/// rate, within the rate and acceleration limits), or a rate ramp to a
/// constant rate. Angles in degrees, unwrapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisMotion {
    Hold { deg: f64 },
    Move { t0_s: f64, deg0: f64, delta_deg: f64, rate_deg_s: f64, accel_deg_s2: f64, t_acc_s: f64, t_flat_s: f64 },
    Rate { t0_s: f64, deg0: f64, rate0_deg_s: f64, rate1_deg_s: f64, accel_deg_s2: f64 },
}

impl AxisMotion {
    /// A move by `delta_deg` from `deg0` starting at `t0_s`. `rate` and
    /// `accel` are magnitudes (> 0).
    pub fn profiled(t0_s: f64, deg0: f64, delta_deg: f64, rate_deg_s: f64, accel_deg_s2: f64) -> Self {
        let d = delta_deg.abs();
        let (v, a) = (rate_deg_s.abs().max(1e-9), accel_deg_s2.abs().max(1e-9));
        let (v, t_acc, t_flat) = if d < v * v / a {
            // Triangle: never reaches the rate limit.
            let v = (d * a).sqrt();
            (v, v / a, 0.0)
        } else {
            (v, v / a, (d - v * v / a) / v)
        };
        AxisMotion::Move { t0_s, deg0, delta_deg, rate_deg_s: v, accel_deg_s2: a, t_acc_s: t_acc, t_flat_s: t_flat }
    }

    /// Angle (deg, unwrapped) and rate (deg/s) at time `t_s`.
    pub fn eval(&self, t_s: f64) -> (f64, f64) {
        match *self {
            AxisMotion::Hold { deg } => (deg, 0.0),
            AxisMotion::Move { t0_s, deg0, delta_deg, rate_deg_s: v, accel_deg_s2: a, t_acc_s, t_flat_s } => {
                let sign = delta_deg.signum();
                let tau = t_s - t0_s;
                let total = 2.0 * t_acc_s + t_flat_s;
                if tau <= 0.0 {
                    (deg0, 0.0)
                } else if tau >= total {
                    (deg0 + delta_deg, 0.0)
                } else if tau < t_acc_s {
                    (deg0 + sign * 0.5 * a * tau * tau, sign * a * tau)
                } else if tau < t_acc_s + t_flat_s {
                    (deg0 + sign * (0.5 * a * t_acc_s * t_acc_s + v * (tau - t_acc_s)), sign * v)
                } else {
                    let r = total - tau;
                    (deg0 + delta_deg - sign * 0.5 * a * r * r, sign * a * r)
                }
            }
            AxisMotion::Rate { t0_s, deg0, rate0_deg_s: r0, rate1_deg_s: r1, accel_deg_s2: a } => {
                let tau = (t_s - t0_s).max(0.0);
                let t_ramp = (r1 - r0).abs() / a.max(1e-9);
                let acc = if r1 >= r0 { a } else { -a };
                if tau < t_ramp {
                    (deg0 + r0 * tau + 0.5 * acc * tau * tau, r0 + acc * tau)
                } else {
                    (deg0 + r0 * t_ramp + 0.5 * acc * t_ramp * t_ramp + r1 * (tau - t_ramp), r1)
                }
            }
        }
    }

    /// When the motion comes to rest at its target (moves), or reaches its
    /// constant rate (rate mode).
    pub fn end_s(&self) -> f64 {
        match *self {
            AxisMotion::Hold { .. } => f64::NEG_INFINITY,
            AxisMotion::Move { t0_s, t_acc_s, t_flat_s, .. } => t0_s + 2.0 * t_acc_s + t_flat_s,
            AxisMotion::Rate { t0_s, rate0_deg_s, rate1_deg_s, accel_deg_s2, .. } => {
                t0_s + (rate1_deg_s - rate0_deg_s).abs() / accel_deg_s2.max(1e-9)
            }
        }
    }
}

/// The short way from `from_deg` to `to_deg`: in (-180, 180]; exactly 180
/// goes the positive way.
pub fn short_way_deg(from_deg: f64, to_deg: f64) -> f64 {
    let d = (to_deg - from_deg).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

/// An angle in [0, 360), as a table reports it.
pub fn wrap_360(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w >= 360.0 {
        0.0
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c0_maps_inner_axis_north_and_up_up() {
        let g = TableGeometry::default();
        let c0 = g.c0();
        let a = Vector3::from(g.inner_axis_body).normalize();
        assert!((c0 * a - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
        assert!((c0 * Vector3::new(0.0, 0.0, 1.0) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-15);
        assert!((c0.determinant() - 1.0).abs() < 1e-14);
        // Outer +90: the inner axis (North at zero) turns counter-clockwise to West.
        let c = g.attitude(&c0, 0.0, 90.0);
        assert!((c * a - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn remount_puts_the_named_axes_north_and_up() {
        let g = TableGeometry::default();
        let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
        let (north, up) = (Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 0.0, 1.0));
        // Explicit: +X up, body +Z along the inner axis (North at zero).
        let c0 = g.remounted([1.0, 0.0, 0.0], Some([0.0, 0.0, 1.0])).c0();
        assert!((c0 * x - up).norm() < 1e-15 && (c0 * z - north).norm() < 1e-15);
        assert!((c0.determinant() - 1.0).abs() < 1e-14);
        // Default rule: the diagonal inner axis is too close to x and y, so the
        // next body axis takes it; with Z up the diagonal stays.
        let c0 = g.remounted([1.0, 0.0, 0.0], None).c0();
        assert!((c0 * y - north).norm() < 1e-15);
        let c0 = g.remounted([0.0, 1.0, 0.0], None).c0();
        assert!((c0 * z - north).norm() < 1e-15);
        assert_eq!(g.remounted([0.0, 0.0, 1.0], None), g);
    }

    #[test]
    fn profile_reaches_target_within_limits() {
        let m = AxisMotion::profiled(2.0, 10.0, -200.0, 20.0, 10.0);
        let (end, rate) = m.eval(m.end_s() + 1.0);
        assert_eq!((end, rate), (-190.0, 0.0));
        let mut last = m.eval(2.0).0;
        let mut t = 2.0;
        while t < m.end_s() {
            t += 1e-3;
            let (deg, rate) = m.eval(t);
            assert!(rate.abs() <= 20.0 + 1e-9 && rate <= 0.0);
            assert!(((deg - last) / 1e-3 - rate).abs() < 0.02, "rate is the derivative");
            last = deg;
        }
        // Triangle profile for a short move.
        let m = AxisMotion::profiled(0.0, 0.0, 5.0, 50.0, 20.0);
        assert!((m.end_s() - 2.0 * (5.0f64 / 20.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn table_error_double_angle_form_matches_direct_sines() {
        let e = TableError::new(3.0, 9);
        for (i, o) in [(0.0, 0.0), (37.0, -120.0), (271.5, 359.9)] {
            let (ir, or) = (i * DEG_RAD, o * DEG_RAD);
            let mut v = e.constant;
            for c in 0..3 {
                for h in 0..2 {
                    let k = (h + 1) as f64;
                    v[c] += e.outer[c][h].0 * (k * or).sin() + e.outer[c][h].1 * (k * or).cos();
                    v[c] += e.inner[c][h].0 * (k * ir).sin() + e.inner[c][h].1 * (k * ir).cos();
                }
            }
            assert!((e.at(i, o) - v).norm() < 1e-18);
            assert!(v.norm() > 0.1 * ARCSEC_RAD && v.norm() < 20.0 * ARCSEC_RAD);
        }
    }

    #[test]
    fn short_way_and_the_180_rule() {
        assert_eq!(short_way_deg(350.0, 10.0), 20.0);
        assert_eq!(short_way_deg(10.0, 350.0), -20.0);
        assert_eq!(short_way_deg(0.0, 180.0), 180.0);
        assert_eq!(short_way_deg(180.0, 0.0), 180.0);
        assert_eq!(short_way_deg(90.0, -90.0), 180.0);
        assert_eq!(wrap_360(-90.0), 270.0);
    }
}
