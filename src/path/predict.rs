//! Covariance-only analysis of a path (`station path check`, the accuracy
//! tests' reference): the path's ideal motion as perfect increments, fed to
//! the engine's [`CovariancePass`] (the filter's propagate/update with the
//! configured noise, no data).

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};

use super::{compile, BodyAxis, Op, TurnAxis};
use crate::config::{Config, TableKind};
use crate::engine::earth::Earth;
use crate::engine::nav::Inc;
use crate::engine::{CovariancePass, EngineError, Prediction};

/// The attitude generator for a path, table or operator.
struct Motion {
    up_n: Vector3<f64>,
    north_n: Vector3<f64>,
    c0: Matrix3<f64>,
    outer: f64,
    inner: f64,
    /// Operator mode: the attitude itself.
    c_op: Matrix3<f64>,
    table: bool,
}

impl Motion {
    fn c_bn(&self) -> Matrix3<f64> {
        if self.table {
            let r_out = Rotation3::from_axis_angle(&Unit::new_normalize(self.up_n), self.outer);
            let r_in = Rotation3::from_axis_angle(&Unit::new_normalize(self.north_n), self.inner);
            r_out.matrix() * r_in.matrix() * self.c0
        } else {
            self.c_op
        }
    }
}

/// The table mount `C_0` (rows: body directions of East, North, Up at zero angles).
fn operator_attitude(up: BodyAxis, mark: Option<BodyAxis>) -> Matrix3<f64> {
    // The named face up and the mark axis north; without one, the next body
    // axis (x -> y -> z -> x) north (the simulated operator's heading is
    // then random: the prediction's is one of them).
    match mark {
        Some(m) => station_drivers::sim::timeline::face_up_toward(up.vector(), m.vector()),
        None => station_drivers::sim::timeline::face_up_attitude(up.vector()),
    }
}

/// Run the filter's covariance over the ideal motion of `cfg.path`.
pub fn predict_sigmas(cfg: &Config) -> Result<Prediction, EngineError> {
    predict_sigmas_with_progress(cfg, &mut |_| {})
}

/// [`predict_sigmas`], telling `progress` the path time done (seconds, about once per second of it).
pub fn predict_sigmas_with_progress(cfg: &Config, progress: &mut dyn FnMut(f64)) -> Result<Prediction, EngineError> {
    let issues = cfg.check();
    if !issues.is_empty() {
        return Err(EngineError::Config(issues));
    }
    let mut pass = CovariancePass::new(&cfg.engine())?;
    let mut next_progress_s = 0.0;
    let motion_s = ideal_increments(cfg, &mut |inc| {
        pass.push(inc);
        if inc.t_s >= next_progress_s {
            next_progress_s = inc.t_s + 1.0;
            progress(inc.t_s);
        }
    });
    pass.finish(motion_s)
}

/// The error-free increments of the path's ideal motion at the nav rate
/// (turns at constant rate, no ramps, no absorbers), with the stillness
/// verdict the front-end would give; returns the duration.
pub fn ideal_increments(cfg: &Config, sink: &mut dyn FnMut(&Inc)) -> f64 {
    let ops = compile(&cfg.path, &cfg.table);
    let earth = Earth::new(&cfg.site);
    let dt = 1.0 / cfg.filter.nav_rate_hz;
    // The data's stillness verdict needs quiet on both sides of an increment.
    let margin_s = cfg.filter.still_margin_s + 2.0 * cfg.filter.still_subwindow_s;
    let geometry = cfg.table.geometry();
    let mut m = Motion {
        up_n: Vector3::z(),
        north_n: Vector3::y(),
        c0: geometry.c0(),
        outer: 0.0,
        inner: 0.0,
        c_op: operator_attitude(BodyAxis::PlusZ, None),
        table: cfg.table.kind != TableKind::None,
    };
    let mut time_s = 0.0;
    let mut emit = |_: &mut (), c_prev: &Matrix3<f64>, c_next: &Matrix3<f64>, still: bool, time_s: &mut f64| {
        // Body rate relative to n from the attitude change (constant over
        // the interval), plus Earth rate; Simpson's rule over the interval.
        let rel = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_prev.transpose() * c_next))
            .scaled_axis();
        let c_mid = c_prev * Rotation3::from_scaled_axis(rel * 0.5).matrix();
        let simpson =
            |v: &dyn Fn(&Matrix3<f64>) -> Vector3<f64>| (v(c_prev) + 4.0 * v(&c_mid) + v(c_next)) * (dt / 6.0);
        let dtheta = rel + simpson(&|c| c.transpose() * earth.wie_n);
        let dv = simpson(&|c| c.transpose() * (-earth.g_n));
        *time_s += dt;
        let inc = Inc {
            t_s: *time_s,
            dt_s: dt,
            dtheta_rad: dtheta,
            dv_m_s: dv,
            still,
            lost_samples: 0,
            gap: false,
            gyro_valid: true,
            lost_dtheta_var_rad2: Vector3::zeros(),
            lost_dv_var_m2_s2: Vector3::zeros(),
        };
        sink(&inc);
    };
    let nav = &mut ();
    let mut motion_s = 0.0;
    for op in &ops {
        match op {
            Op::Dwell { seconds } => {
                let n = (seconds / dt).round() as usize;
                let c = m.c_bn();
                for k in 0..n {
                    let tk = k as f64 * dt;
                    let still = tk >= margin_s && tk + margin_s <= *seconds;
                    emit(nav, &c, &c, still, &mut time_s);
                }
                motion_s += seconds;
            }
            Op::MoveTo { axis, deg, rate_deg_s } | Op::Turn { axis, deg, rate_deg_s } => {
                let delta_deg = match op {
                    Op::MoveTo { .. } => {
                        let cur = if *axis == TurnAxis::Inner { m.inner } else { m.outer }.to_degrees();
                        let mut d = (deg - cur) % 360.0;
                        if d > 180.0 {
                            d -= 360.0;
                        }
                        if d < -180.0 {
                            d += 360.0;
                        }
                        d
                    }
                    _ => *deg,
                };
                let dur = delta_deg.abs() / rate_deg_s.abs().max(1e-9);
                let n = (dur / dt).ceil().max(1.0) as usize;
                let step = delta_deg.to_radians() / n as f64;
                for _ in 0..n {
                    let c_prev = m.c_bn();
                    match axis {
                        TurnAxis::Inner => m.inner += step,
                        TurnAxis::Outer => m.outer += step,
                        TurnAxis::Vertical => {
                            m.c_op = Rotation3::from_axis_angle(&Vector3::z_axis(), step).matrix() * m.c_op;
                        }
                    }
                    emit(nav, &c_prev, &m.c_bn(), false, &mut time_s);
                }
                motion_s += n as f64 * dt;
            }
            Op::Reorient { up, inner_axis, mark_axis } => {
                // A hand re-mount: a smooth turn taking the current attitude
                // to the new one over the nominal 30 s. On a table the unit
                // is re-mounted with `up` along the table's up at zero and
                // the simulator's rule for the body axis along the inner axis.
                let start = m.c_bn();
                let target = if m.table {
                    m.c0 = geometry.remounted(up.vector(), inner_axis.map(BodyAxis::vector)).c0();
                    m.c_bn()
                } else {
                    operator_attitude(*up, *mark_axis)
                };
                let rel =
                    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(target * start.transpose()))
                        .scaled_axis();
                let n = (30.0 / dt) as usize;
                let mut c = start;
                for _ in 0..n {
                    let c_next = Rotation3::from_scaled_axis(rel / n as f64).matrix() * c;
                    emit(nav, &c, &c_next, false, &mut time_s);
                    c = c_next;
                }
                m.c_op = target;
                motion_s += 30.0;
            }
            Op::StepStart { .. } => {}
        }
    }
    motion_s
}
