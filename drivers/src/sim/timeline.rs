//! Offline motion: a whole path laid out in time, for the table or for an
//! operator's hands, built op by op and then followed by the IMU.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::config::{SimConfig, SimOperatorConfig};
use super::geometry::{short_way_deg, wrap_360, AxisMotion, TableError, TableGeometry};
use super::imu::{Motion, Pose};
use super::world::{exp_so3, rot_up, DEG_RAD};

/// Which table axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableAxis {
    Inner,
    Outer,
}

/// A still interval of the path, with what the station is told about it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StillDwell {
    /// Path step (0-based) this dwell belongs to; `None` for the initial alignment.
    pub step: Option<usize>,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// Table-reported axis angles, [0, 360) (table paths only).
    pub inner_deg: Option<f64>,
    pub outer_deg: Option<f64>,
    /// The attitude the table's angles imply (nominal geometry, no table
    /// error): row-major `C_b^n`. Table paths only.
    pub c_b_n_reported: Option<[[f64; 3]; 3]>,
    /// Operator paths: the body face that was put up.
    pub up_body: Option<[f64; 3]>,
}

/// A path step's start.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepMark {
    pub index: usize,
    pub name: String,
    pub t_s: f64,
}

fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

fn to_rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

/// Face-up mount: the body face `up_b` points Up; the next body axis
/// (cyclically) points North.
pub fn face_up_attitude(up_b: [f64; 3]) -> Matrix3<f64> {
    let u = Vector3::from(up_b).normalize();
    face_up_toward(up_b, super::geometry::next_body_axis(&u).into())
}

/// Body face `up_b` up and the horizontal body direction `north_b` north
/// (rows: body directions of East, North, Up); `north_b` is made
/// perpendicular to `up_b` first.
pub fn face_up_toward(up_b: [f64; 3], north_b: [f64; 3]) -> Matrix3<f64> {
    let u = Vector3::from(up_b).normalize();
    let n = Vector3::from(north_b);
    let n = (n - u * u.dot(&n)).normalize();
    let e = n.cross(&u);
    Matrix3::from_rows(&[e.transpose(), n.transpose(), u.transpose()])
}

/// Rotation interpolated along the geodesic from `a` to `b` by `s` in [0, 1].
fn slerp(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, s: f64) -> Matrix3<f64> {
    let q = a.try_slerp(b, s, 1e-12).unwrap_or(*a);
    q.to_rotation_matrix().into_inner()
}

/// A re-mount by hand: from one attitude to another, lifted and set down.
#[derive(Debug, Clone)]
pub(crate) struct Remount {
    pub(crate) t0_s: f64,
    pub(crate) t1_s: f64,
    pub(crate) q0: UnitQuaternion<f64>,
    pub(crate) q1: UnitQuaternion<f64>,
    pub(crate) lift_m: f64,
}

impl Remount {
    pub(crate) fn pose(&self, t_s: f64) -> Pose {
        let d = self.t1_s - self.t0_s;
        let s = ((t_s - self.t0_s) / d).clamp(0.0, 1.0);
        let c = slerp(&self.q0, &self.q1, min_jerk(s));
        // Height lift_m sin^2(pi s): velocity and acceleration in closed form.
        let pi = std::f64::consts::PI;
        let vel = self.lift_m * pi / d * (2.0 * pi * s).sin();
        let acc = self.lift_m * 2.0 * pi * pi / (d * d) * (2.0 * pi * s).cos();
        Pose { c_m_n: c, vel_n_m_s: Vector3::new(0.0, 0.0, vel), accel_n_m_s2: Vector3::new(0.0, 0.0, acc) }
    }
}

/// The table's attitude at axis angles: nominal geometry plus the table's
/// own error, computed with shared sines.
#[derive(Debug, Clone)]
pub struct TableKinematics {
    pub geometry: TableGeometry,
    error: Option<TableError>,
}

impl TableKinematics {
    pub fn new(geometry: TableGeometry, cfg: &SimConfig) -> Self {
        let error =
            (cfg.table.attitude_error_arcsec > 0.0).then(|| TableError::new(cfg.table.attitude_error_arcsec, cfg.seed));
        Self { geometry, error }
    }

    /// True mount attitude with this `C_0` (which changes on a re-mount).
    pub fn attitude(&self, c0: &Matrix3<f64>, inner_deg: f64, outer_deg: f64) -> Matrix3<f64> {
        let (si, ci) = (inner_deg * DEG_RAD).sin_cos();
        let (so, co) = (outer_deg * DEG_RAD).sin_cos();
        let nominal = TableGeometry::attitude_sin_cos(c0, si, ci, so, co);
        match &self.error {
            Some(e) => exp_so3(&e.at_sin_cos(si, ci, so, co)) * nominal,
            None => nominal,
        }
    }
}

/// A table path in time: each axis a sequence of motions; re-mounts between.
#[derive(Debug, Clone)]
pub struct TableTimeline {
    kin: TableKinematics,
    inner: Vec<(f64, AxisMotion)>,
    outer: Vec<(f64, AxisMotion)>,
    mounts: Vec<(f64, Matrix3<f64>)>,
    remounts: Vec<Remount>,
    pub duration_s: f64,
}

fn motion_at(list: &[(f64, AxisMotion)], t_s: f64) -> (f64, f64) {
    let i = list.partition_point(|(t0, _)| *t0 <= t_s);
    list[i.saturating_sub(1)].1.eval(t_s)
}

impl TableTimeline {
    /// Nominal axis angles (unwrapped deg) at `t_s`.
    pub fn angles_deg(&self, t_s: f64) -> (f64, f64) {
        (motion_at(&self.inner, t_s).0, motion_at(&self.outer, t_s).0)
    }
}

impl Motion for TableTimeline {
    fn pose(&self, t_s: f64) -> Pose {
        if let Some(r) = self.remounts.iter().find(|r| t_s > r.t0_s && t_s < r.t1_s) {
            return r.pose(t_s);
        }
        let m = self.mounts.partition_point(|(t0, _)| *t0 <= t_s);
        let c0 = &self.mounts[m.saturating_sub(1)].1;
        let (i, o) = self.angles_deg(t_s);
        Pose::still(self.kin.attitude(c0, i, o))
    }
}

/// Lays a table path out in time, op by op.
pub struct TableTimelineBuilder {
    tl: TableTimeline,
    t_s: f64,
    inner_deg: f64,
    outer_deg: f64,
    step: Option<usize>,
    dwells: Vec<StillDwell>,
    steps: Vec<StepMark>,
    rng: ChaCha8Rng,
    reorient_s: f64,
}

impl TableTimelineBuilder {
    pub fn new(geometry: TableGeometry, cfg: &SimConfig) -> Self {
        let c0 = geometry.c0();
        let kin = TableKinematics::new(geometry, cfg);
        Self {
            tl: TableTimeline {
                kin,
                inner: vec![(f64::NEG_INFINITY, AxisMotion::Hold { deg: 0.0 })],
                outer: vec![(f64::NEG_INFINITY, AxisMotion::Hold { deg: 0.0 })],
                mounts: vec![(f64::NEG_INFINITY, c0)],
                remounts: Vec::new(),
                duration_s: 0.0,
            },
            t_s: 0.0,
            inner_deg: 0.0,
            outer_deg: 0.0,
            step: None,
            dwells: Vec::new(),
            steps: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed_7ab1_e000_0002),
            reorient_s: cfg.operator.reorient_s,
        }
    }

    pub fn now_s(&self) -> f64 {
        self.t_s
    }

    pub fn step_start(&mut self, index: usize, name: &str) {
        self.step = Some(index);
        self.steps.push(StepMark { index, name: name.to_string(), t_s: self.t_s });
    }

    fn axis_list(&mut self, axis: TableAxis) -> (&mut Vec<(f64, AxisMotion)>, &mut f64) {
        match axis {
            TableAxis::Inner => (&mut self.tl.inner, &mut self.inner_deg),
            TableAxis::Outer => (&mut self.tl.outer, &mut self.outer_deg),
        }
    }

    /// Turn an axis by a signed angle, profiled within the table's limits.
    pub fn turn(&mut self, axis: TableAxis, delta_deg: f64, rate_deg_s: f64) {
        let g = &self.tl.kin.geometry;
        let rate = rate_deg_s.abs().min(g.rate_limit_deg_s);
        let acc = g.accel_limit_deg_s2;
        let t0 = self.t_s;
        let (list, deg) = self.axis_list(axis);
        let m = AxisMotion::profiled(t0, *deg, delta_deg, rate, acc);
        list.push((t0, m));
        *deg += delta_deg;
        self.t_s = m.end_s().max(t0);
    }

    /// Move an axis to an absolute angle the short way (180: the positive way).
    pub fn move_to(&mut self, axis: TableAxis, deg: f64, rate_deg_s: f64) {
        let from = match axis {
            TableAxis::Inner => self.inner_deg,
            TableAxis::Outer => self.outer_deg,
        };
        let d = short_way_deg(from, deg);
        if d != 0.0 {
            self.turn(axis, d, rate_deg_s);
        }
    }

    /// A re-mount on the table: the unit is taken off and put back with
    /// body face `up_b` up and body axis `inner_b` (or the default rule of
    /// [`TableGeometry::remounted`]) along the inner axis.
    pub fn remount(&mut self, up_b: [f64; 3], inner_b: Option<[f64; 3]>) {
        let t0 = self.t_s;
        let c_before = self.tl.pose(t0).c_m_n;
        let c0 = self.tl.kin.geometry.remounted(up_b, inner_b).c0();
        let t1 = t0 + self.reorient_s * self.rng.random_range(0.8..1.2);
        let c_after = self.tl.kin.attitude(&c0, self.inner_deg, self.outer_deg);
        self.tl.remounts.push(Remount {
            t0_s: t0,
            t1_s: t1,
            q0: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_before)),
            q1: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_after)),
            lift_m: 0.0,
        });
        self.tl.mounts.push((t1, c0));
        self.t_s = t1;
    }

    pub fn dwell(&mut self, seconds: f64) {
        let t0 = self.t_s;
        self.t_s += seconds.max(0.0);
        let (i, o) = (wrap_360(self.inner_deg), wrap_360(self.outer_deg));
        let m = self.tl.mounts.last().map(|m| m.1).unwrap_or_else(|| self.tl.kin.geometry.c0());
        let c = self.tl.kin.geometry.attitude(&m, i, o);
        let axes2 = self.tl.kin.geometry.axes >= 2;
        self.dwells.push(StillDwell {
            step: self.step,
            t_start_s: t0,
            t_end_s: self.t_s,
            inner_deg: axes2.then_some(i),
            outer_deg: Some(o),
            c_b_n_reported: Some(to_rows(&c)),
            up_body: None,
        });
    }

    pub fn finish(mut self) -> (TableTimeline, Vec<StillDwell>, Vec<StepMark>) {
        self.tl.duration_s = self.t_s;
        (self.tl, self.dwells, self.steps)
    }
}

#[derive(Debug, Clone)]
enum OpSeg {
    Still { c: Matrix3<f64> },
    Turn { psi0: f64, dpsi: f64, face: Matrix3<f64>, wobble: Vector3<f64> },
    Remount(Remount),
}

/// An operator's path in time: the unit on a leveled base, turned by hand.
#[derive(Debug, Clone)]
pub struct OperatorTimeline {
    base: Matrix3<f64>,
    segs: Vec<(f64, f64, OpSeg)>,
    pub duration_s: f64,
}

fn operator_pose(base: &Matrix3<f64>, segs: &[(f64, f64, OpSeg)], t_s: f64) -> Pose {
    let i = segs.partition_point(|(t0, _, _)| *t0 <= t_s).saturating_sub(1);
    let (t0, t1, seg) = &segs[i];
    let s = if t1 > t0 { ((t_s - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 1.0 };
    match seg {
        OpSeg::Still { c } => Pose::still(*c),
        OpSeg::Turn { psi0, dpsi, face, wobble } => {
            let w = (std::f64::consts::PI * s).sin().powi(2);
            let c = base * exp_so3(&(wobble * w)) * rot_up(psi0 + dpsi * min_jerk(s)) * face;
            Pose::still(c)
        }
        OpSeg::Remount(r) => r.pose(t_s),
    }
}

impl Motion for OperatorTimeline {
    fn pose(&self, t_s: f64) -> Pose {
        operator_pose(&self.base, &self.segs, t_s)
    }
}

/// Live use (`sim serve` without a table): the operator acts when told.
impl Motion for OperatorTimelineBuilder {
    fn pose(&self, t_s: f64) -> Pose {
        operator_pose(&self.base, &self.segs, t_s)
    }
}

/// Lays an operator path out in time: imperfect human rates, angles and tilts.
pub struct OperatorTimelineBuilder {
    cfg: SimOperatorConfig,
    rng: ChaCha8Rng,
    base: Matrix3<f64>,
    face: Matrix3<f64>,
    up_b: [f64; 3],
    psi: f64,
    t_s: f64,
    segs: Vec<(f64, f64, OpSeg)>,
    step: Option<usize>,
    dwells: Vec<StillDwell>,
    steps: Vec<StepMark>,
}

impl OperatorTimelineBuilder {
    pub fn new(cfg: &SimConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0be7_a70e_0000_0003);
        let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let tilt = cfg.operator.level_error_deg * DEG_RAD;
        let base = exp_so3(&Vector3::new(dir.cos() * tilt, dir.sin() * tilt, 0.0));
        let up_b = [0.0, 0.0, 1.0];
        let psi = rng.random_range(0.0..std::f64::consts::TAU);
        let face = face_up_attitude(up_b);
        let c = base * rot_up(psi) * face;
        Self {
            cfg: cfg.operator.clone(),
            rng,
            base,
            face,
            up_b,
            psi,
            t_s: 0.0,
            segs: vec![(f64::NEG_INFINITY, 0.0, OpSeg::Still { c })],
            step: None,
            dwells: Vec::new(),
            steps: Vec::new(),
        }
    }

    fn current(&self) -> Matrix3<f64> {
        self.base * rot_up(self.psi) * self.face
    }

    pub fn now_s(&self) -> f64 {
        self.t_s
    }

    /// Live use: the unit rests until `t_s`; the next action starts there.
    pub fn idle_until(&mut self, t_s: f64) {
        self.t_s = self.t_s.max(t_s);
    }

    pub fn step_start(&mut self, index: usize, name: &str) {
        self.step = Some(index);
        self.steps.push(StepMark { index, name: name.to_string(), t_s: self.t_s });
    }

    fn hold(&mut self) {
        let c = self.current();
        self.segs.push((self.t_s, self.t_s, OpSeg::Still { c }));
    }

    /// A hand turn about the vertical by about `deg` at about `rate_deg_s`.
    pub fn turn_vertical(&mut self, deg: f64, rate_deg_s: f64) {
        let spread = self.cfg.rate_spread;
        let factor = if spread > 0.0 { self.rng.random_range(1.0 - spread..1.0 + spread) } else { 1.0 };
        // Minimum-jerk turn: mean rate is the asked rate, peak 1.875x.
        let dur = (deg.abs() / rate_deg_s.abs().max(1e-3) * factor).max(0.5);
        let err: f64 = self.rng.sample::<f64, _>(StandardNormal) * self.cfg.angle_error_deg;
        let dpsi = (deg + err) * DEG_RAD;
        let dir: f64 = self.rng.random_range(0.0..std::f64::consts::TAU);
        let amp = self.cfg.tilt_deg * DEG_RAD * self.rng.random_range(0.3..1.0);
        let wobble = Vector3::new(dir.cos(), dir.sin(), 0.0) * amp;
        let t0 = self.t_s;
        self.segs.push((t0, t0 + dur, OpSeg::Turn { psi0: self.psi, dpsi, face: self.face, wobble }));
        self.psi += dpsi;
        self.t_s = t0 + dur;
        self.hold();
    }

    /// Pick the unit up and put it down with body face `up_b` up: at a
    /// heading of its own, or with the horizontal body axis `mark_b` toward
    /// the base's reference mark (north) as told, within the operator's
    /// heading error.
    pub fn reorient(&mut self, up_b: [f64; 3], mark_b: Option<[f64; 3]>) {
        let c_before = self.current();
        let dur = self.cfg.reorient_s * self.rng.random_range(0.8..1.2);
        self.up_b = up_b;
        // Drawn either way: a path without marks keeps its random stream.
        self.psi = self.rng.random_range(0.0..std::f64::consts::TAU);
        match mark_b {
            Some(m) => {
                self.face = face_up_toward(up_b, m);
                self.psi = self.rng.sample::<f64, _>(StandardNormal) * self.cfg.heading_error_deg * DEG_RAD;
            }
            None => self.face = face_up_attitude(up_b),
        }
        let c_after = self.current();
        let t0 = self.t_s;
        let r = Remount {
            t0_s: t0,
            t1_s: t0 + dur,
            q0: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_before)),
            q1: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_after)),
            lift_m: self.cfg.lift_m,
        };
        self.segs.push((t0, t0 + dur, OpSeg::Remount(r)));
        self.t_s = t0 + dur;
        self.hold();
    }

    pub fn dwell(&mut self, seconds: f64) {
        let t0 = self.t_s;
        self.t_s += seconds.max(0.0);
        self.dwells.push(StillDwell {
            step: self.step,
            t_start_s: t0,
            t_end_s: self.t_s,
            inner_deg: None,
            outer_deg: None,
            c_b_n_reported: None,
            up_body: Some(self.up_b),
        });
    }

    pub fn finish(self) -> (OperatorTimeline, Vec<StillDwell>, Vec<StepMark>) {
        (OperatorTimeline { base: self.base, segs: self.segs, duration_s: self.t_s }, self.dwells, self.steps)
    }
}
