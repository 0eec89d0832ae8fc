//! The Kalman filter: block-sparse predict, zero-velocity update in Joseph
//! form, symmetric `P`. The filter holds only the covariance: after every
//! update the whole correction is fed back (velocity and attitude into the
//! navigation, parameters into the sensor compensation), so the error state
//! is zero between updates (closed loop).

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::model::{ConsiderSens, ConsiderVec, Cov, Phi11, Phi12, PhiC, StateVec, DV, N, NC, NN, NP, PHI};

/// The Kalman gain of a zero-velocity update (`N x 3`).
pub type Gain = SMatrix<f64, N, 3>;

#[derive(Debug, Clone)]
pub struct Kalman {
    pub p: Cov,
}

impl Kalman {
    pub fn new(p0_diag: &StateVec) -> Self {
        Self { p: Cov::from_diagonal(p0_diag) }
    }

    /// `P = Phi P Phi^T + Q`, with `Phi = [[Phi11, Phi12], [0, I]]` and a
    /// diagonal `Q`. The parameter block of `P` is untouched by `Phi`.
    pub fn predict(&mut self, phi11: &Phi11, phi12: &Phi12, q_diag: &StateVec) {
        let a = self.p.fixed_view::<NN, NN>(0, 0).into_owned();
        let b = self.p.fixed_view::<NN, NP>(0, NN).into_owned();
        let d = self.p.fixed_view::<NP, NP>(NN, NN).into_owned();
        let x = phi11 * b + phi12 * d;
        let y = phi11 * a + phi12 * b.transpose();
        let a_new = y * phi11.transpose() + x * phi12.transpose();
        let a_sym = 0.5 * (a_new + a_new.transpose());
        self.p.fixed_view_mut::<NN, NN>(0, 0).copy_from(&a_sym);
        self.p.fixed_view_mut::<NN, NP>(0, NN).copy_from(&x);
        self.p.fixed_view_mut::<NP, NN>(NN, 0).copy_from(&x.transpose());
        for i in 0..N {
            self.p[(i, i)] += q_diag[i];
        }
    }

    /// Zero-velocity update: `z = V_computed` (the truth is zero), `H = [I 0]`,
    /// `R = r_var I`. Returns the state correction `K z`; `P` is updated in
    /// Joseph form and kept symmetric. `None` if the innovation covariance is
    /// not invertible (the update is skipped).
    pub fn zupt(&mut self, v_n_m_s: &Vector3<f64>, r_var: f64) -> Option<StateVec> {
        self.zupt_with_gain(v_n_m_s, r_var).map(|(dx, _)| dx)
    }

    /// [`Self::zupt`], also returning the gain `K` (for the consider sensitivity).
    pub fn zupt_with_gain(&mut self, v_n_m_s: &Vector3<f64>, r_var: f64) -> Option<(StateVec, Gain)> {
        let s = self.p.fixed_view::<3, 3>(DV.start, DV.start) + Matrix3::identity() * r_var;
        let s_inv = s.try_inverse()?;
        let pht: Gain = self.p.fixed_view::<N, 3>(0, DV.start).into_owned();
        let k = pht * s_inv;
        let dx = k * v_n_m_s;
        // (I - K H) P
        let hp = self.p.fixed_view::<3, N>(DV.start, 0).into_owned();
        let l = self.p - k * hp;
        // (I - K H) P (I - K H)^T + K R K^T
        let lh = l.fixed_view::<N, 3>(0, DV.start).into_owned();
        let p_new = l - lh * k.transpose() + (k * k.transpose()) * r_var;
        self.p = 0.5 * (p_new + p_new.transpose());
        Some((dx, k))
    }

    /// Process noise of a moment: what a bridged data gap may have put into
    /// the attitude (`phi`, nav frame, rad^2) and velocity ((m/s)^2) errors.
    pub fn add_navigation_noise(&mut self, phi: &Matrix3<f64>, dv: &Matrix3<f64>) {
        let mut a = self.p.fixed_view_mut::<3, 3>(PHI.start, PHI.start);
        a += phi;
        let mut b = self.p.fixed_view_mut::<3, 3>(DV.start, DV.start);
        b += dv;
    }

    pub fn sigma(&self, i: usize) -> f64 {
        self.p[(i, i)].max(0.0).sqrt()
    }

    pub fn diag(&self) -> StateVec {
        self.p.diagonal()
    }

    /// Forget the navigation errors (a re-alignment after a gap): their
    /// variances back to the priors, their correlations with the parameters
    /// dropped; the parameter block is kept.
    pub fn reset_navigation(&mut self, nav_var: &[f64; NN]) {
        for i in 0..NN {
            for j in 0..N {
                self.p[(i, j)] = 0.0;
                self.p[(j, i)] = 0.0;
            }
        }
        for (i, v) in nav_var.iter().enumerate() {
            self.p[(i, i)] = *v;
        }
    }
}

/// Consider analysis of the parameters the filter does not estimate (the
/// applied stage-1 record's residual accelerometer scale factor and
/// misalignment, `c`, covariance `diag(var_c)`): the filter's gain stays
/// its own (its estimates do not change), and the sensitivity
/// `S = d(error)/dc` is carried beside `P`. The true error is
/// `e = e_0 + S c` with `e_0` the error `P` describes (Joseph form: `P` is
/// right for any gain) and `c` independent of it, so the covariance of the
/// error is `P + S diag(var_c) S^T`.
///
/// Closed-loop feedback moves the estimate into the navigation and the
/// compensation but does not change the error itself, so it leaves `S`
/// alone: `S` changes only by `Phi` (predict) and `I - K H` (update), and
/// its navigation rows are replaced when the navigation re-aligns.
#[derive(Debug, Clone)]
pub struct Consider {
    pub s: ConsiderSens,
    pub var_c: ConsiderVec,
}

impl Consider {
    pub fn new(var_c: ConsiderVec) -> Self {
        Self { s: ConsiderSens::zeros(), var_c }
    }

    /// `S <- Phi S + Phi_c` (`Phi` as in [`Kalman::predict`]; the parameter
    /// rows of `S` are constant).
    pub fn predict(&mut self, phi11: &Phi11, phi12: &Phi12, phi_c: &PhiC) {
        let nav = phi11 * self.s.fixed_rows::<NN>(0) + phi12 * self.s.fixed_rows::<NP>(NN) + phi_c;
        self.s.fixed_rows_mut::<NN>(0).copy_from(&nav);
    }

    /// `S <- (I - K H) S` with `H = [I 0]` (velocity).
    pub fn update(&mut self, k: &Gain) {
        let hs = self.s.fixed_rows::<3>(DV.start).into_owned();
        self.s -= k * hs;
    }

    /// The diagonal of `S diag(var_c) S^T`: each state's variance from `c`.
    pub fn diag(&self) -> StateVec {
        let mut d = StateVec::zeros();
        for i in 0..N {
            let mut v = 0.0;
            for j in 0..NC {
                v += self.s[(i, j)] * self.s[(i, j)] * self.var_c[j];
            }
            d[i] = v;
        }
        d
    }

    /// `S diag(var_c) S^T`.
    pub fn cov(&self) -> Cov {
        let mut scaled = self.s;
        for j in 0..NC {
            let w = self.var_c[j];
            scaled.column_mut(j).scale_mut(w);
        }
        scaled * self.s.transpose()
    }

    /// A re-alignment: the navigation error is the new alignment's, whose
    /// sensitivity to `c` is `s_nav`; the parameter rows are kept.
    pub fn reset_navigation(&mut self, s_nav: &PhiC) {
        self.s.fixed_rows_mut::<NN>(0).copy_from(s_nav);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd() -> Cov {
        let mut m = Cov::zeros();
        for i in 0..N {
            for j in 0..N {
                m[(i, j)] = ((i * 7 + j * 3) % 11) as f64 * 0.01;
            }
        }
        m * m.transpose() + Cov::identity()
    }

    #[test]
    fn block_predict_equals_the_full_product() {
        let mut kf = Kalman { p: spd() };
        let mut phi11 = Phi11::identity();
        let mut phi12 = Phi12::zeros();
        for i in 0..NN {
            for j in 0..NN {
                phi11[(i, j)] += 0.01 * ((i + 2 * j) % 5) as f64;
            }
            for j in 0..NP {
                phi12[(i, j)] = 0.02 * ((3 * i + j) % 7) as f64 - 0.05;
            }
        }
        let q = StateVec::from_fn(|i, _| 1e-3 * (i + 1) as f64);
        let mut phi = Cov::identity();
        phi.fixed_view_mut::<NN, NN>(0, 0).copy_from(&phi11);
        phi.fixed_view_mut::<NN, NP>(0, NN).copy_from(&phi12);
        let full = phi * kf.p * phi.transpose() + Cov::from_diagonal(&q);
        kf.predict(&phi11, &phi12, &q);
        assert!((kf.p - full).norm() < 1e-12 * full.norm());
    }

    #[test]
    fn joseph_update_equals_the_textbook_form() {
        let p0 = spd();
        let mut kf = Kalman { p: p0 };
        let v = Vector3::new(0.1, -0.2, 0.3);
        let r = 0.05;
        let dx = kf.zupt(&v, r).unwrap();
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
        let s = h * p0 * h.transpose() + Matrix3::identity() * r;
        let k = p0 * h.transpose() * s.try_inverse().unwrap();
        let p_ref = (Cov::identity() - k * h) * p0;
        assert!((kf.p - p_ref).norm() < 1e-10 * p_ref.norm());
        assert!((dx - k * v).norm() < 1e-12);
        assert_eq!(kf.p, kf.p.transpose());
    }

    /// The consider recursion is the augmented system's: with `c` as extra
    /// states of zero dynamics, the filter's own gain (zero on `c`), the
    /// full covariance's `x` block is `P + S Var_c S^T`.
    #[test]
    fn consider_equals_the_augmented_covariance_with_the_filters_gain() {
        const NA: usize = N + NC;
        let mut kf = Kalman { p: spd() };
        let var_c = ConsiderVec::from_fn(|j, _| 1e-2 * (j + 1) as f64);
        let mut con = Consider::new(var_c);
        let mut pa = SMatrix::<f64, NA, NA>::zeros();
        pa.fixed_view_mut::<N, N>(0, 0).copy_from(&kf.p);
        for j in 0..NC {
            pa[(N + j, N + j)] = var_c[j];
        }
        let q = StateVec::from_fn(|i, _| 1e-3 * (i + 1) as f64);
        for step in 0..5 {
            let mut phi11 = Phi11::identity();
            let mut phi12 = Phi12::zeros();
            let mut phi_c = PhiC::zeros();
            for i in 0..NN {
                for j in 0..NN {
                    phi11[(i, j)] += 0.01 * ((i + 2 * j + step) % 5) as f64;
                }
                for j in 0..NP {
                    phi12[(i, j)] = 0.02 * ((3 * i + j + step) % 7) as f64 - 0.05;
                }
                for j in 0..NC {
                    phi_c[(i, j)] = 0.03 * ((i + 5 * j + step) % 4) as f64 - 0.04;
                }
            }
            kf.predict(&phi11, &phi12, &q);
            con.predict(&phi11, &phi12, &phi_c);
            let mut phia = SMatrix::<f64, NA, NA>::identity();
            phia.fixed_view_mut::<NN, NN>(0, 0).copy_from(&phi11);
            phia.fixed_view_mut::<NN, NP>(0, NN).copy_from(&phi12);
            phia.fixed_view_mut::<NN, NC>(0, N).copy_from(&phi_c);
            let mut qa = SMatrix::<f64, NA, NA>::zeros();
            qa.fixed_view_mut::<N, N>(0, 0).copy_from(&Cov::from_diagonal(&q));
            pa = phia * pa * phia.transpose() + qa;
            let r = 0.05;
            let (_, k) = kf.zupt_with_gain(&Vector3::new(0.1, -0.2, 0.3), r).unwrap();
            con.update(&k);
            let mut ka = SMatrix::<f64, NA, 3>::zeros();
            ka.fixed_view_mut::<N, 3>(0, 0).copy_from(&k);
            let mut ha = SMatrix::<f64, 3, NA>::zeros();
            ha.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
            let l = SMatrix::<f64, NA, NA>::identity() - ka * ha;
            pa = l * pa * l.transpose() + ka * ka.transpose() * r;
            let total = kf.p + con.cov();
            let want = pa.fixed_view::<N, N>(0, 0).into_owned();
            assert!((total - want).norm() < 1e-10 * want.norm(), "step {step}");
            let cross = pa.fixed_view::<N, NC>(0, N).into_owned();
            let want_cross = ConsiderSens::from_fn(|i, j| con.s[(i, j)] * var_c[j]);
            assert!((cross - want_cross).norm() < 1e-10 * want_cross.norm().max(1e-30), "step {step}");
            assert!((con.diag() - con.cov().diagonal()).norm() < 1e-12 * con.diag().norm());
        }
    }
}
