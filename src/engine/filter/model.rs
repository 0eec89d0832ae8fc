//! The 21-state error model of stage 2 (the paper's eq. 1-6).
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

/// Number of states.
pub const N: usize = 21;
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
pub const LAYOUT: [StateRange; 6] = [DV, PHI, NABLA, EPS, DK, MIS];

/// State names, in index order.
pub const STATE_NAMES: [&str; N] = [
    "dV_E", "dV_N", "dV_U", "phi_E", "phi_N", "phi_U", "nabla_x", "nabla_y", "nabla_z", "eps_x", "eps_y", "eps_z",
    "dk_x", "dk_y", "dk_z", "M_xy", "M_xz", "M_yx", "M_yz", "M_zx", "M_zy",
];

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
}

impl Params {
    pub fn from_state(x: &StateVec) -> Self {
        let v = |r: StateRange| Vector3::new(x[r.start], x[r.start + 1], x[r.start + 2]);
        let mut mis = [0.0; 6];
        for (k, m) in mis.iter_mut().enumerate() {
            *m = x[MIS.start + k];
        }
        Self { nabla_m_s2: v(NABLA), eps_rad_s: v(EPS), dk: v(DK), mis }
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
    }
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
            }
        }
        self.count += 1;
    }

    pub fn clear(&mut self) {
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
        (g11, g12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SiteConfig;
    use crate::engine::earth::Earth;
    use crate::engine::strapdown::Strapdown;
    use nalgebra::UnitQuaternion;

    /// Exact increments of a unit turning about a tilted body axis with a
    /// varying rate, on a still base.
    fn motion(earth: &Earth, c0: UnitQuaternion<f64>, n: usize, dt: f64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let angle = |t: f64| 0.6 * t + 0.2 * (1.3 * t).sin();
        let rate = |t: f64| 0.6 + 0.26 * (1.3 * t).cos();
        let truth = |t: f64| c0 * UnitQuaternion::from_scaled_axis(axis * angle(t));
        let sub = 32;
        let h = dt / sub as f64;
        (0..n)
            .map(|k| {
                let (mut dth, mut dv) = (Vector3::zeros(), Vector3::zeros());
                for j in 0..sub {
                    let t = k as f64 * dt + (j as f64 + 0.5) * h;
                    let c_nb = truth(t).inverse();
                    dth += (axis * rate(t) + c_nb * earth.wie_n) * h;
                    dv += (c_nb * (-earth.g_n)) * h;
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
        for (dth, dv) in incs {
            truth.update(dth, dv, dt);
            let dth_m = k * dth + p.eps_rad_s * dt;
            let dv_m = dv + p.nabla_m_s2 * dt;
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
        let f = f_matrix(&c, &(c * fb), &w, &earth.wie_n);
        assert!((g11 - f.fixed_view::<NN, NN>(0, 0) * dt).norm() < 1e-12);
        assert!((g12 - f.fixed_view::<NN, NP>(0, NN) * dt).norm() < 1e-12);
        let mut cacc = ConsiderAccum::default();
        cacc.add(&c, &(fb * dt));
        let fc = f_c_matrix(&c, &fb);
        assert!((cacc.integral_f() - fc.fixed_rows::<NN>(0) * dt).norm() < 1e-12);
        assert_eq!(fc.fixed_rows::<NP>(NN), SMatrix::<f64, NP, NC>::zeros());
        assert_eq!(STATE_NAMES.len(), LAYOUT.iter().map(|r| r.len).sum::<usize>());
        for w in LAYOUT.windows(2) {
            assert_eq!(w[0].end(), w[1].start);
        }
    }
}
