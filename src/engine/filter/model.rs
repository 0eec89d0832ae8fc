//! The error model of stage 2: the paper's 21 states (eq. 1-6), and the
//! extended model's 13 accelerometer states after them (`filter.model`).
//!
//! # The one sign convention (every sign below derives from it)
//!
//! * Attitude error `phi` (navigation frame, ENU, rad):
//!   `C_b^n_computed = (I - [phi x]) C_b^n_true`.
//! * Velocity error: `dV = V_computed - V_true` (ENU, m/s). The base does not
//!   translate, so `V_true = 0` while still and `dV = V_computed`.
//! * Sensor errors are "measured minus true" (docs/icd.md section 5):
//!   `w_meas = w + eps + dK w + M w`, `f_meas = f + nabla`.
//! * Parameter states are the residuals left by the compensation in use:
//!   `x = p_true - p_compensated` (so the estimate is `p_comp + x_hat`), and
//!   `dw = eps + dK w + M w` uses the measured (compensated) body rate `w`.
//!
//! Derivation. The computed attitude obeys
//! `dC^/dt = C^ [(w + dw) x] - [w_ie x] C^`, the truth the same without `dw`.
//! With `C^ = (I - [phi x]) C` and first order in the errors,
//! `-[phi' x] C = C [dw x] + [w_ie x][phi x] C - [phi x][w_ie x] C`, i.e.
//!
//! ```text
//! phi' = -w_ie^n x phi - C_b^n dw                                    (att)
//! ```
//!
//! The computed velocity obeys `dV^/dt = C^ (f + nabla) - 2 w_ie x V^ + g`,
//! the truth `0 = C f + g` (still base; position fixed, so no gravity error):
//!
//! ```text
//! dV' = f^n x phi + C_b^n nabla - 2 w_ie^n x dV                      (vel)
//! ```
//!
//! (`-[phi x] f^n = f^n x phi`; level and still, `f^n = [0 0 g]`, this is
//! `dV_E' = -g phi_N`, `dV_N' = +g phi_E`: the paper's opposite sign of
//! `g phi_N` comes from its opposite definition of `phi`.) Parameters are
//! random constants: `x' = 0` (plus a small random walk in Q).
//!
//! Over a filter interval the transition is `Phi = I + G + G^2/2` with
//! `G = integral F dt`; `G` is accumulated exactly from the increments:
//! `integral C dt`, `integral f^n dt = sum C dv`, and
//! `integral C[:,i] w_j dt = sum C[:,i] dtheta_j`.
//! The test `jacobian_matches_finite_differences` checks `Phi` against finite
//! differences of the nonlinear strapdown error propagation.
//!
//! # The extended model: the accelerometers as a whole (states 21-33)
//!
//! The body frame is the accelerometers' own: the x accelerometer along x,
//! the y accelerometer in the x-y plane, so their misalignment is lower
//! triangular (`Ma_yx`, `Ma_zx`, `Ma_zy`); the gyro misalignments are
//! relative to this frame. The x accelerometer is the navigation point; the
//! y and z ones sit at `r_y`, `r_z` from it (body axes, the size effect).
//! The accelerometer channel is `tau` late. Measured minus true:
//!
//! ```text
//! f_meas(t) = f(t - tau) + nabla + (dKa + Ma) f + e_i e_i^T A r_i      (row i = y, z)
//!           ~ f + nabla + (dKa + Ma) f + [size effect] + tau w x f
//! A = [w' x] + [w x]^2       (a point r on the body: w' x r + w x (w x r))
//! ```
//!
//! (`f(t - tau) = f - tau f'`, and on a base that does not translate
//! `f^b' = -w x f^b`.) The navigation compensates with the estimates
//! (`NavCore::compensate`); the residuals enter (vel) like `nabla`:
//!
//! ```text
//! dV' += C (diag(f) dka + dMa f + sum_{i=y,z} e_i (A[i,:] dr_i) + dtau w x f)
//! F[:, dka_j] = C[:,j] f_j           F[:, Ma_rc] = C[:,r] f_c
//! F[:, r_i,k] = C[:,i] A[i,k]        F[:, tau]   = C (w x f)
//! ```
//!
//! Over an interval, exactly from the increments: `sum C[:,j] dv_k`, and,
//! with `w = dtheta / dt` and `w'` its second-order backward difference
//! ([`RateHistory`]), `sum C[:,i] A[i,k] dt` and `sum C (dtheta x dv) / dt`.
//! `jacobian_matches_finite_differences` checks all 34 columns against
//! the nonlinear strapdown fed with each accelerometer's own specific
//! force at its own position, late by `tau` (not this linearisation).
//!
//! # Consider parameters (the applied stage-1 record's own error)
//!
//! The front-end compensates the accelerometers with the stage-1 record:
//! `f_comp = A^-1 (f_meas - b^)`, `A^ = I + dKa^ + Ma^` (the stage-1 model
//! `f_meas = b + (I + dKa + Ma) f`, `Ma` with row = the sensing axis, as the
//! gyros' `M`). With the residuals `c = p_true - p_applied`, as for the
//! states (`dKa = dKa^ + diag(dka)`, `Ma = Ma^ + dMa`), first order:
//! `f_comp = f + (b - b^) + diag(f) dka + dMa f` (`A^-1 ~ I` to 1e-4 on a
//! term already of order 1e-6). The bias residual adds to `nabla` (a state);
//! the other 9, `c = [dka_x dka_y dka_z, dMa_xy xz yx yz zx zy]`, are not
//! estimated ("consider" parameters) and enter like `nabla` does in (vel):
//!
//! ```text
//! dV' = ... + C_b^n (diag(f_b) dka + dMa f_b)   =>   F_c[:, dka_j] = C[:,j] f_j,
//!                                                     F_c[:, Ma_rc] = C[:,r] f_c
//! ```
//!
//! (rows dV only). Over an interval `G_c = integral F_c dt` is exact from the
//! increments: `sum C[:,i] dv_j` ([`ConsiderAccum`]), and with the
//! augmented transition `[[Phi, Phi_c], [0, I]] = I + Ga + Ga^2/2`,
//! `Phi_c = G_c + G11 G_c / 2`. The test
//! `consider_jacobian_matches_finite_differences` checks it.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Number of states (the extended model; `paper21` uses the first 21 and
/// holds the rest at zero with zero variance).
pub const N: usize = 34;
/// The paper's states.
pub const N_PAPER: usize = 21;
/// Navigation error states (velocity and attitude).
pub const NN: usize = 6;
/// Parameter states.
pub const NP: usize = N - NN;

/// A named block of the state vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateRange {
    pub name: &'static str,
    pub start: usize,
    pub len: usize,
    /// Units of the states in this block inside the filter.
    pub unit: &'static str,
}

impl StateRange {
    pub const fn end(&self) -> usize {
        self.start + self.len
    }
}

// The state layout: the one table (order per docs/method.md).
pub const DV: StateRange = StateRange { name: "dV", start: 0, len: 3, unit: "m/s" };
pub const PHI: StateRange = StateRange { name: "phi", start: 3, len: 3, unit: "rad" };
pub const NABLA: StateRange = StateRange { name: "nabla", start: 6, len: 3, unit: "m/s^2" };
pub const EPS: StateRange = StateRange { name: "eps", start: 9, len: 3, unit: "rad/s" };
pub const DK: StateRange = StateRange { name: "dk", start: 12, len: 3, unit: "1" };
pub const MIS: StateRange = StateRange { name: "M", start: 15, len: 6, unit: "1" };
/// Accelerometer scale-factor error (extended model).
pub const KA: StateRange = StateRange { name: "dka", start: 21, len: 3, unit: "1" };
/// Accelerometer misalignment, lower triangular `yx zx zy` (extended model).
pub const MA: StateRange = StateRange { name: "Ma", start: 24, len: 3, unit: "1" };
/// Size effect: `r_y` (x y z) then `r_z` (x y z), metres (extended model).
pub const ARM: StateRange = StateRange { name: "r", start: 27, len: 6, unit: "m" };
/// Accelerometer delay relative to the gyros (extended model).
pub const TAU: StateRange = StateRange { name: "tau", start: 33, len: 1, unit: "s" };
pub const LAYOUT: [StateRange; 10] = [DV, PHI, NABLA, EPS, DK, MIS, KA, MA, ARM, TAU];

/// State names, in index order.
pub const STATE_NAMES: [&str; N] = [
    "dV_E", "dV_N", "dV_U", "phi_E", "phi_N", "phi_U", "nabla_x", "nabla_y", "nabla_z", "eps_x", "eps_y", "eps_z",
    "dk_x", "dk_y", "dk_z", "M_xy", "M_xz", "M_yx", "M_yz", "M_zx", "M_zy", "dka_x", "dka_y", "dka_z", "Ma_yx",
    "Ma_zx", "Ma_zy", "ry_x", "ry_y", "ry_z", "rz_x", "rz_y", "rz_z", "tau",
];

/// (row, column) of each accelerometer misalignment state in `Ma`.
pub const ACCEL_MIS_PAIRS: [(usize, usize); 3] = [(1, 0), (2, 0), (2, 1)];

/// (row, column) of each misalignment state in `M`, in state order.
pub const MIS_PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)];

pub type StateVec = SVector<f64, N>;
pub type Cov = SMatrix<f64, N, N>;
pub type Phi11 = SMatrix<f64, NN, NN>;
pub type Phi12 = SMatrix<f64, NN, NP>;

/// Number of consider parameters (stage-1 accelerometer scale factor 3,
/// misalignment 6; see the module notes).
pub const NC: usize = 9;
/// Consider parameter names, in order (misalignments as `MIS_PAIRS`).
pub const CONSIDER_NAMES: [&str; NC] =
    ["dka_x", "dka_y", "dka_z", "Ma_xy", "Ma_xz", "Ma_yx", "Ma_yz", "Ma_zx", "Ma_zy"];

/// `S = d(x) / dc`, `x` the error state (`p_true - p_comp`: an estimate
/// moves by `+S` per unit of the applied record, `c = truth - record`).
pub type ConsiderSens = SMatrix<f64, N, NC>;
/// The navigation rows of the consider transition (`Phi_c`).
pub type PhiC = SMatrix<f64, NN, NC>;
pub type ConsiderVec = SVector<f64, NC>;

/// The residual specific-force error matrix `diag(dka) + dMa` of a consider vector.
pub fn consider_accel_matrix(c: &ConsiderVec) -> Matrix3<f64> {
    let mut m = Matrix3::from_diagonal(&Vector3::new(c[0], c[1], c[2]));
    for (k, &(r, col)) in MIS_PAIRS.iter().enumerate() {
        m[(r, col)] = c[3 + k];
    }
    m
}

/// The continuous-time `F_c` at one instant (rows `dV`; for tests).
pub fn f_c_matrix(c_bn: &Matrix3<f64>, f_b: &Vector3<f64>) -> ConsiderSens {
    let mut f = ConsiderSens::zeros();
    for j in 0..3 {
        f.fixed_view_mut::<3, 1>(DV.start, j).copy_from(&(c_bn.column(j) * f_b[j]));
    }
    for (k, &(r, c)) in MIS_PAIRS.iter().enumerate() {
        f.fixed_view_mut::<3, 1>(DV.start, 3 + k).copy_from(&(c_bn.column(r) * f_b[c]));
    }
    f
}

/// Accumulates `G_c = integral F_c dt` over a filter interval: only kept
/// when a stage-1 record is applied.
#[derive(Debug, Clone, Default)]
pub struct ConsiderAccum {
    /// `sv[i][j] = sum C[:,i] dv_j`.
    sv: [[Vector3<f64>; 3]; 3],
}

impl ConsiderAccum {
    pub fn add(&mut self, c_bn_mid: &Matrix3<f64>, dv_m_s: &Vector3<f64>) {
        for i in 0..3 {
            let col = c_bn_mid.column(i).into_owned();
            for j in 0..3 {
                self.sv[i][j] += col * dv_m_s[j];
            }
        }
    }

    pub fn clear(&mut self) {
        *self = Self::default();
    }

    /// `G_c` (navigation rows).
    pub fn integral_f(&self) -> PhiC {
        let mut g = PhiC::zeros();
        for j in 0..3 {
            g.fixed_view_mut::<3, 1>(DV.start, j).copy_from(&self.sv[j][j]);
        }
        for (k, &(r, c)) in MIS_PAIRS.iter().enumerate() {
            g.fixed_view_mut::<3, 1>(DV.start, 3 + k).copy_from(&self.sv[r][c]);
        }
        g
    }

    /// `Phi_c = G_c + G11 G_c / 2`, with the interval's `G11` (from
    /// [`TransitionAccum::transition_and_g11`]).
    pub fn transition(&self, g11: &Phi11) -> PhiC {
        let gc = self.integral_f();
        gc + 0.5 * g11 * gc
    }
}

/// The parameter part of the state as sensor-error matrices.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Params {
    pub nabla_m_s2: Vector3<f64>,
    pub eps_rad_s: Vector3<f64>,
    pub dk: Vector3<f64>,
    /// Off-diagonal in state order `xy xz yx yz zx zy`.
    pub mis: [f64; 6],
    /// Accelerometer scale-factor error (extended model).
    pub ka: Vector3<f64>,
    /// Accelerometer misalignment `yx zx zy` (extended model).
    pub ma: [f64; 3],
    /// Positions of the y and z accelerometers relative to the x one, m.
    pub arm_y_m: Vector3<f64>,
    pub arm_z_m: Vector3<f64>,
    /// Accelerometer delay, s.
    pub tau_s: f64,
}

impl Params {
    pub fn from_state(x: &StateVec) -> Self {
        let v = |r: StateRange| Vector3::new(x[r.start], x[r.start + 1], x[r.start + 2]);
        let mut mis = [0.0; 6];
        for (k, m) in mis.iter_mut().enumerate() {
            *m = x[MIS.start + k];
        }
        let ma = [x[MA.start], x[MA.start + 1], x[MA.start + 2]];
        Self {
            nabla_m_s2: v(NABLA),
            eps_rad_s: v(EPS),
            dk: v(DK),
            mis,
            ka: v(KA),
            ma,
            arm_y_m: Vector3::new(x[ARM.start], x[ARM.start + 1], x[ARM.start + 2]),
            arm_z_m: Vector3::new(x[ARM.start + 3], x[ARM.start + 4], x[ARM.start + 5]),
            tau_s: x[TAU.start],
        }
    }

    pub fn write_state(&self, x: &mut StateVec) {
        for i in 0..3 {
            x[NABLA.start + i] = self.nabla_m_s2[i];
            x[EPS.start + i] = self.eps_rad_s[i];
            x[DK.start + i] = self.dk[i];
        }
        for k in 0..6 {
            x[MIS.start + k] = self.mis[k];
        }
        for i in 0..3 {
            x[KA.start + i] = self.ka[i];
            x[MA.start + i] = self.ma[i];
            x[ARM.start + i] = self.arm_y_m[i];
            x[ARM.start + 3 + i] = self.arm_z_m[i];
        }
        x[TAU.start] = self.tau_s;
    }

    /// `dKa + Ma`: the accelerometers' linear error matrix (extended model).
    pub fn accel_matrix(&self) -> Matrix3<f64> {
        let mut m = Matrix3::from_diagonal(&self.ka);
        for (k, &(r, c)) in ACCEL_MIS_PAIRS.iter().enumerate() {
            m[(r, c)] = self.ma[k];
        }
        m
    }

    /// Whether any extended-model parameter is non-zero.
    pub fn has_accel_extended(&self) -> bool {
        self.ka != Vector3::zeros()
            || self.ma != [0.0; 3]
            || self.arm_y_m != Vector3::zeros()
            || self.arm_z_m != Vector3::zeros()
            || self.tau_s != 0.0
    }

    /// `dK + M`: the gyro's linear error matrix.
    pub fn gyro_matrix(&self) -> Matrix3<f64> {
        let mut m = Matrix3::from_diagonal(&self.dk);
        for (k, &(r, c)) in MIS_PAIRS.iter().enumerate() {
            m[(r, c)] = self.mis[k];
        }
        m
    }

    pub fn add(&mut self, other: &Params) {
        self.nabla_m_s2 += other.nabla_m_s2;
        self.eps_rad_s += other.eps_rad_s;
        self.dk += other.dk;
        for k in 0..6 {
            self.mis[k] += other.mis[k];
        }
        self.ka += other.ka;
        for k in 0..3 {
            self.ma[k] += other.ma[k];
        }
        self.arm_y_m += other.arm_y_m;
        self.arm_z_m += other.arm_z_m;
        self.tau_s += other.tau_s;
    }
}

/// The angular acceleration at the middle of each increment from the rates
/// of it and the two before (`w = dtheta / dt`, the interval's mean rate):
/// the second-order backward difference `(3 w_k - 4 w_k-1 + w_k-2) / 2 dt`,
/// so the size effect's `w'` is not half an increment late.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RateHistory {
    prev: [Option<Vector3<f64>>; 2],
}

impl RateHistory {
    pub fn w_dot(&mut self, w: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        let d = match self.prev {
            [Some(p1), Some(p2)] => (3.0 * w - 4.0 * p1 + p2) / (2.0 * dt_s),
            [Some(p1), None] => (w - p1) / dt_s,
            _ => Vector3::zeros(),
        };
        self.prev = [Some(*w), self.prev[0]];
        d
    }
}

/// `A = [w' x] + [w x]^2`: a point `r` fixed on the body accelerates by
/// `A r` relative to the body's origin (body axes).
pub fn size_effect_matrix(w_rad_s: &Vector3<f64>, w_dot_rad_s2: &Vector3<f64>) -> Matrix3<f64> {
    let wx = w_rad_s.cross_matrix();
    w_dot_rad_s2.cross_matrix() + wx * wx
}

/// What the extended model's accelerometer errors `p` add to the measured
/// specific force, body axes (first order): `(dKa + Ma) f + size effect +
/// tau w x f`. The navigation subtracts this with its estimates; the
/// Jacobian is its derivative.
pub fn accel_error_m_s2(
    p: &Params,
    f_b: &Vector3<f64>,
    w_rad_s: &Vector3<f64>,
    w_dot_rad_s2: &Vector3<f64>,
) -> Vector3<f64> {
    let a = size_effect_matrix(w_rad_s, w_dot_rad_s2);
    let mut e = p.accel_matrix() * f_b + w_rad_s.cross(f_b) * p.tau_s;
    e[1] += a.row(1).dot(&p.arm_y_m.transpose());
    e[2] += a.row(2).dot(&p.arm_z_m.transpose());
    e
}

/// The continuous-time `F` at one instant (for tests and documentation; the
/// filter uses [`TransitionAccum`], which integrates the same entries).
pub fn f_matrix(c_bn: &Matrix3<f64>, f_n: &Vector3<f64>, w_b: &Vector3<f64>, wie_n: &Vector3<f64>) -> Cov {
    let mut f = Cov::zeros();
    f.fixed_view_mut::<3, 3>(DV.start, DV.start).copy_from(&(-2.0 * wie_n.cross_matrix()));
    f.fixed_view_mut::<3, 3>(DV.start, PHI.start).copy_from(&f_n.cross_matrix());
    f.fixed_view_mut::<3, 3>(DV.start, NABLA.start).copy_from(c_bn);
    f.fixed_view_mut::<3, 3>(PHI.start, PHI.start).copy_from(&(-wie_n.cross_matrix()));
    f.fixed_view_mut::<3, 3>(PHI.start, EPS.start).copy_from(&(-c_bn));
    for j in 0..3 {
        f.fixed_view_mut::<3, 1>(PHI.start, DK.start + j).copy_from(&(-c_bn.column(j) * w_b[j]));
    }
    for (k, &(r, c)) in MIS_PAIRS.iter().enumerate() {
        f.fixed_view_mut::<3, 1>(PHI.start, MIS.start + k).copy_from(&(-c_bn.column(r) * w_b[c]));
    }
    f
}

/// The extended model's columns of `F` (rows `dV`) at one instant, given the
/// body-frame specific force, rate and angular acceleration.
pub fn f_matrix_accel(c_bn: &Matrix3<f64>, f_b: &Vector3<f64>, w_b: &Vector3<f64>, w_dot_b: &Vector3<f64>) -> Cov {
    let mut f = Cov::zeros();
    for j in 0..3 {
        f.fixed_view_mut::<3, 1>(DV.start, KA.start + j).copy_from(&(c_bn.column(j) * f_b[j]));
    }
    for (k, &(r, c)) in ACCEL_MIS_PAIRS.iter().enumerate() {
        f.fixed_view_mut::<3, 1>(DV.start, MA.start + k).copy_from(&(c_bn.column(r) * f_b[c]));
    }
    let a = size_effect_matrix(w_b, w_dot_b);
    for (n, i) in [1usize, 2].iter().enumerate() {
        for k in 0..3 {
            f.fixed_view_mut::<3, 1>(DV.start, ARM.start + 3 * n + k).copy_from(&(c_bn.column(*i) * a[(*i, k)]));
        }
    }
    f.fixed_view_mut::<3, 1>(DV.start, TAU.start).copy_from(&(c_bn * w_b.cross(f_b)));
    f
}

/// Accumulates `G = integral F dt` over a filter interval from the
/// navigation's increments (the time-varying blocks of `F` are linear in
/// `C`, `C dv` and `C[:,i] dtheta_j`, so sums are exact).
#[derive(Debug, Clone, Default)]
pub struct TransitionAccum {
    pub dt_s: f64,
    c_dt: Matrix3<f64>,
    fn_dt: Vector3<f64>,
    /// `s[i][j] = sum C[:,i] dtheta_j`.
    s: [[Vector3<f64>; 3]; 3],
    /// `sv[i][j] = sum C[:,i] dv_j` (accelerometer scale factor, misalignment).
    sv: [[Vector3<f64>; 3]; 3],
    /// `arm[n][k] = sum C[:,i] A[i,k] dt`, `i = n + 1` (size effect).
    arm: [[Vector3<f64>; 3]; 2],
    /// `sum C (dtheta x dv) / dt` (delay).
    delay: Vector3<f64>,
    /// The rates before (kept across intervals; forgotten at a restart),
    /// for the angular acceleration.
    rates: RateHistory,
    pub count: u32,
}

impl TransitionAccum {
    pub fn add(&mut self, c_bn_mid: &Matrix3<f64>, dtheta_rad: &Vector3<f64>, dv_m_s: &Vector3<f64>, dt_s: f64) {
        self.dt_s += dt_s;
        self.c_dt += c_bn_mid * dt_s;
        self.fn_dt += c_bn_mid * dv_m_s;
        for i in 0..3 {
            let col = c_bn_mid.column(i).into_owned();
            for j in 0..3 {
                self.s[i][j] += col * dtheta_rad[j];
                self.sv[i][j] += col * dv_m_s[j];
            }
        }
        let w = dtheta_rad / dt_s;
        let w_dot = self.rates.w_dot(&w, dt_s);
        let a = size_effect_matrix(&w, &w_dot);
        for n in 0..2 {
            let col = c_bn_mid.column(n + 1).into_owned();
            for k in 0..3 {
                self.arm[n][k] += col * (a[(n + 1, k)] * dt_s);
            }
        }
        self.delay += c_bn_mid * dtheta_rad.cross(dv_m_s) / dt_s;
        self.count += 1;
    }

    /// A new interval (the rate history is kept).
    pub fn clear(&mut self) {
        let rates = self.rates;
        *self = Self::default();
        self.rates = rates;
    }

    /// A restart of the navigation: the rate history goes too.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// `Phi = I + G + G^2/2` in blocks: `G = [[G11, G12], [0, 0]]` (the
    /// parameter rows are zero), so `Phi = [[Phi11, Phi12], [0, I]]`.
    pub fn transition(&self, wie_n: &Vector3<f64>) -> (Phi11, Phi12) {
        let (phi11, phi12, _) = self.transition_and_g11(wie_n);
        (phi11, phi12)
    }

    /// [`Self::transition`] and `G11` (for the consider transition).
    pub fn transition_and_g11(&self, wie_n: &Vector3<f64>) -> (Phi11, Phi12, Phi11) {
        let (g11, g12) = self.integral_f(wie_n);
        let phi11 = Phi11::identity() + g11 + 0.5 * g11 * g11;
        let phi12 = g12 + 0.5 * g11 * g12;
        (phi11, phi12, g11)
    }

    /// `G = integral F dt` over the interval, in blocks.
    pub fn integral_f(&self, wie_n: &Vector3<f64>) -> (Phi11, Phi12) {
        let mut g11 = Phi11::zeros();
        let w = wie_n.cross_matrix() * self.dt_s;
        g11.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-2.0 * w));
        g11.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.fn_dt.cross_matrix());
        g11.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-w));
        let mut g12 = Phi12::zeros();
        let o = NABLA.start - NN;
        g12.fixed_view_mut::<3, 3>(0, o).copy_from(&self.c_dt);
        let o = EPS.start - NN;
        g12.fixed_view_mut::<3, 3>(3, o).copy_from(&(-self.c_dt));
        for j in 0..3 {
            g12.fixed_view_mut::<3, 1>(3, DK.start - NN + j).copy_from(&(-self.s[j][j]));
        }
        for (k, &(r, c)) in MIS_PAIRS.iter().enumerate() {
            g12.fixed_view_mut::<3, 1>(3, MIS.start - NN + k).copy_from(&(-self.s[r][c]));
        }
        for j in 0..3 {
            g12.fixed_view_mut::<3, 1>(0, KA.start - NN + j).copy_from(&self.sv[j][j]);
        }
        for (k, &(r, c)) in ACCEL_MIS_PAIRS.iter().enumerate() {
            g12.fixed_view_mut::<3, 1>(0, MA.start - NN + k).copy_from(&self.sv[r][c]);
        }
        for n in 0..2 {
            for k in 0..3 {
                g12.fixed_view_mut::<3, 1>(0, ARM.start - NN + 3 * n + k).copy_from(&self.arm[n][k]);
            }
        }
        g12.fixed_view_mut::<3, 1>(0, TAU.start - NN).copy_from(&self.delay);
        (g11, g12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::earth::Earth;
    use crate::engine::strapdown::Strapdown;
    use crate::engine::SiteConfig;
    use nalgebra::UnitQuaternion;

    /// Exact increments of a unit turning about a tilted body axis with a
    /// varying rate, on a still base.
    fn motion(earth: &Earth, c0: UnitQuaternion<f64>, n: usize, dt: f64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        motion_with(earth, c0, n, dt, &Params::default())
    }

    /// [`motion`] as the accelerometers of `p` see it, from the physics, not
    /// the model: accelerometer `i` reads its own axis of the specific force
    /// at its own position (the x one at the turning point, `p.arm_y_m` and
    /// `p.arm_z_m` from it), `p.tau_s` late (its increment is that of
    /// `[t0 - tau, t1 - tau]`). No other error.
    fn motion_with(
        earth: &Earth,
        c0: UnitQuaternion<f64>,
        n: usize,
        dt: f64,
        p: &Params,
    ) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let angle = |t: f64| 0.6 * t + 0.2 * (1.3 * t).sin();
        let rate = |t: f64| 0.6 + 0.26 * (1.3 * t).cos();
        let truth = |t: f64| c0 * UnitQuaternion::from_scaled_axis(axis * angle(t));
        let arms = [Vector3::zeros(), p.arm_y_m, p.arm_z_m];
        // Specific force of accelerometer i at time t (body axes, its own
        // axis): the point C r_i accelerates and moves relative to the Earth.
        let force = |t: f64, i: usize| {
            let c_bn = truth(t);
            let hh = 1e-3;
            let pos = |t: f64| truth(t) * arms[i];
            let a_n = (pos(t + hh) - 2.0 * pos(t) + pos(t - hh)) / (hh * hh);
            let v_n = (pos(t + hh) - pos(t - hh)) / (2.0 * hh);
            (c_bn.inverse() * (a_n + 2.0 * earth.wie_n.cross(&v_n) - earth.g_n))[i]
        };
        let sub = 32;
        let h = dt / sub as f64;
        (0..n)
            .map(|k| {
                let (mut dth, mut dv) = (Vector3::zeros(), Vector3::zeros());
                for j in 0..sub {
                    let t = k as f64 * dt + (j as f64 + 0.5) * h;
                    let c_nb = truth(t).inverse();
                    dth += (axis * rate(t) + c_nb * earth.wie_n) * h;
                    if p.arm_y_m == Vector3::zeros() && p.arm_z_m == Vector3::zeros() && p.tau_s == 0.0 {
                        dv += (c_nb * (-earth.g_n)) * h;
                    } else {
                        let tl = t - p.tau_s;
                        dv += Vector3::new(force(tl, 0), force(tl, 1), force(tl, 2)) * h;
                    }
                }
                (dth, dv)
            })
            .collect()
    }

    /// The error of a computed solution against the true one, per the convention.
    fn error_state(truth: &Strapdown, comp: &Strapdown) -> SVector<f64, NN> {
        let dv = comp.v_n_m_s - truth.v_n_m_s;
        // C^ C^T = Rot(-phi)  =>  phi = axis-angle of C C^T.
        let phi = (truth.q_bn * comp.q_bn.inverse()).scaled_axis();
        SVector::<f64, NN>::from_iterator(dv.iter().chain(phi.iter()).copied())
    }

    /// Propagate a computed solution with state `x0` (initial dV, phi and
    /// sensor errors) next to the truth; return the final navigation error.
    fn propagate(
        earth: &Earth,
        c0: UnitQuaternion<f64>,
        incs: &[(Vector3<f64>, Vector3<f64>)],
        dt: f64,
        x0: &StateVec,
    ) -> SVector<f64, NN> {
        let mut truth = Strapdown::new(earth, c0);
        let phi0 = Vector3::new(x0[PHI.start], x0[PHI.start + 1], x0[PHI.start + 2]);
        let c_comp = UnitQuaternion::from_scaled_axis(-phi0) * c0;
        let mut comp = Strapdown::new(earth, c_comp);
        comp.v_n_m_s = Vector3::new(x0[0], x0[1], x0[2]);
        let p = Params::from_state(x0);
        let k = Matrix3::identity() + p.gyro_matrix();
        let a = Matrix3::identity() + p.accel_matrix();
        // The accelerometers' own increments, when the size effect or delay is perturbed.
        let acc = if p.arm_y_m != Vector3::zeros() || p.arm_z_m != Vector3::zeros() || p.tau_s != 0.0 {
            motion_with(earth, c0, incs.len(), dt, &p)
        } else {
            incs.to_vec()
        };
        for ((dth, dv), (_, dv_acc)) in incs.iter().zip(&acc) {
            truth.update(dth, dv, dt);
            let dth_m = k * dth + p.eps_rad_s * dt;
            let dv_m = a * dv_acc + p.nabla_m_s2 * dt;
            comp.update(&dth_m, &dv_m, dt);
        }
        error_state(&truth, &comp)
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let earth = Earth::new(&SiteConfig::default());
        let c0 = UnitQuaternion::from_euler_angles(0.2, -0.4, 1.1);
        let dt = 0.005;
        let per = 10; // increments per filter interval
        let intervals = 40; // 2 s
        let incs = motion(&earth, c0, per * intervals, dt);
        // The filter's transition over the same increments, chained.
        let mut sd = Strapdown::new(&earth, c0);
        let mut phi_total = Cov::identity();
        let mut acc = TransitionAccum::default();
        for (k, (dth, dv)) in incs.iter().enumerate() {
            let info = sd.update(dth, dv, dt);
            acc.add(&info.c_bn_mid, dth, dv, dt);
            if (k + 1) % per == 0 {
                let (p11, p12) = acc.transition(&earth.wie_n);
                let mut phi = Cov::identity();
                phi.fixed_view_mut::<NN, NN>(0, 0).copy_from(&p11);
                phi.fixed_view_mut::<NN, NP>(0, NN).copy_from(&p12);
                phi_total = phi * phi_total;
                acc.clear();
            }
        }
        // Per-state perturbation sizes: small enough for linearity, large
        // enough above round-off.
        let h = |i: usize| match i {
            0..=2 => 1e-3,
            3..=5 => 1e-5,
            6..=8 => 1e-4,
            9..=11 => 1e-6,
            27..=32 => 1e-3, // m
            33 => 1e-5,      // s
            _ => 1e-5,
        };
        for j in 0..N {
            let mut xp = StateVec::zeros();
            xp[j] = h(j);
            let mut xm = StateVec::zeros();
            xm[j] = -h(j);
            let col = (propagate(&earth, c0, &incs, dt, &xp) - propagate(&earth, c0, &incs, dt, &xm)) / (2.0 * h(j));
            let model = phi_total.fixed_view::<NN, 1>(0, j).into_owned();
            let scale = col.norm().max(model.norm());
            assert!(scale > 0.0 || j == usize::MAX, "state {} has no effect", STATE_NAMES[j]);
            let err = (col - model).norm() / scale;
            assert!(
                err < 2e-3,
                "state {}: finite difference {:?} vs model {:?} (rel. error {err})",
                STATE_NAMES[j],
                col.transpose(),
                model.transpose()
            );
        }
    }

    /// Propagate a computed solution whose accelerometers carry the
    /// residual stage-1 error `c` next to the truth (no other error).
    fn propagate_c(
        earth: &Earth,
        c0: UnitQuaternion<f64>,
        incs: &[(Vector3<f64>, Vector3<f64>)],
        dt: f64,
        c: &ConsiderVec,
    ) -> SVector<f64, NN> {
        let mut truth = Strapdown::new(earth, c0);
        let mut comp = Strapdown::new(earth, c0);
        let a = Matrix3::identity() + consider_accel_matrix(c);
        for (dth, dv) in incs {
            truth.update(dth, dv, dt);
            comp.update(dth, &(a * dv), dt);
        }
        error_state(&truth, &comp)
    }

    #[test]
    fn consider_jacobian_matches_finite_differences() {
        let earth = Earth::new(&SiteConfig::default());
        let c0 = UnitQuaternion::from_euler_angles(-0.3, 0.7, 2.1);
        let dt = 0.005;
        let per = 10;
        let intervals = 40;
        let incs = motion(&earth, c0, per * intervals, dt);
        // The filter's sensitivity over the same increments: S <- Phi S + Phi_c.
        let mut sd = Strapdown::new(&earth, c0);
        let mut s = ConsiderSens::zeros();
        let mut acc = TransitionAccum::default();
        let mut cacc = ConsiderAccum::default();
        for (k, (dth, dv)) in incs.iter().enumerate() {
            let info = sd.update(dth, dv, dt);
            acc.add(&info.c_bn_mid, dth, dv, dt);
            cacc.add(&info.c_bn_mid, dv);
            if (k + 1) % per == 0 {
                let (p11, p12, g11) = acc.transition_and_g11(&earth.wie_n);
                let s_nav = p11 * s.fixed_rows::<NN>(0) + p12 * s.fixed_rows::<NP>(NN) + cacc.transition(&g11);
                s.fixed_rows_mut::<NN>(0).copy_from(&s_nav);
                acc.clear();
                cacc.clear();
            }
        }
        let h = 1e-5;
        for j in 0..NC {
            let mut cp = ConsiderVec::zeros();
            cp[j] = h;
            let col = (propagate_c(&earth, c0, &incs, dt, &cp) - propagate_c(&earth, c0, &incs, dt, &-cp)) / (2.0 * h);
            let model = s.fixed_view::<NN, 1>(0, j).into_owned();
            let scale = col.norm().max(model.norm());
            // Each parameter moves the velocity by metres per second per unit.
            assert!(scale > 1.0, "consider parameter {} has no effect ({scale})", CONSIDER_NAMES[j]);
            let err = (col - model).norm() / scale;
            assert!(
                err < 2e-3,
                "consider parameter {}: finite difference {:?} vs model {:?} (rel. error {err})",
                CONSIDER_NAMES[j],
                col.transpose(),
                model.transpose()
            );
        }
        // A sign flipped in F_c would fail above; so would a transposed
        // misalignment (row = sensing axis): check one explicitly.
        let mut swapped = ConsiderVec::zeros();
        swapped[3] = h; // Ma_xy
        let m = consider_accel_matrix(&swapped);
        assert_eq!((m[(0, 1)], m[(1, 0)]), (h, 0.0));
    }

    #[test]
    fn f_matrix_and_accumulator_agree_on_one_step() {
        let earth = Earth::new(&SiteConfig::default());
        let c = *UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3).to_rotation_matrix().matrix();
        let w = Vector3::new(0.1, -0.2, 0.3);
        let fb = c.transpose() * (-earth.g_n);
        let dt = 1e-3;
        let mut acc = TransitionAccum::default();
        acc.add(&c, &(w * dt), &(fb * dt), dt);
        let (g11, g12) = acc.integral_f(&earth.wie_n);
        // One increment: no rate history yet, so no angular acceleration.
        let f = f_matrix(&c, &(c * fb), &w, &earth.wie_n) + f_matrix_accel(&c, &fb, &w, &Vector3::zeros());
        assert!((g11 - f.fixed_view::<NN, NN>(0, 0) * dt).norm() < 1e-12);
        assert!((g12 - f.fixed_view::<NN, NP>(0, NN) * dt).norm() < 1e-12);
        let mut cacc = ConsiderAccum::default();
        cacc.add(&c, &(fb * dt));
        let fc = f_c_matrix(&c, &fb);
        assert!((cacc.integral_f() - fc.fixed_rows::<NN>(0) * dt).norm() < 1e-12);
        assert_eq!(fc.fixed_rows::<NP>(NN), SMatrix::<f64, NP, NC>::zeros());
        // A second increment at another rate: the angular acceleration is
        // the backward difference of the rates.
        let w2 = Vector3::new(0.3, 0.1, -0.2);
        acc.add(&c, &(w2 * dt), &(fb * dt), dt);
        let (_, g12_2) = acc.integral_f(&earth.wie_n);
        let f2 = f_matrix_accel(&c, &fb, &w2, &((w2 - w) / dt));
        let accel_cols = KA.start - NN..N - NN;
        let d = g12_2 - g12 - f2.fixed_view::<NN, NP>(0, NN) * dt;
        for j in accel_cols {
            assert!(d.column(j).norm() < 1e-12, "{} {}", STATE_NAMES[NN + j], d.column(j));
        }
        // The compensation's error model and the Jacobian are one: each
        // extended column is C times the specific-force error of a unit state.
        let w_dot = Vector3::new(0.7, -0.4, 0.2);
        let fa = f_matrix_accel(&c, &fb, &w2, &w_dot);
        for j in KA.start..N {
            let mut x = StateVec::zeros();
            x[j] = 1.0;
            let e = c * accel_error_m_s2(&Params::from_state(&x), &fb, &w2, &w_dot);
            assert!((fa.fixed_view::<3, 1>(DV.start, j) - e).norm() < 1e-12, "{}", STATE_NAMES[j]);
        }
        assert_eq!(STATE_NAMES.len(), LAYOUT.iter().map(|r| r.len).sum::<usize>());
        for w in LAYOUT.windows(2) {
            assert_eq!(w[0].end(), w[1].start);
        }
    }
}
