//! The Kalman filter: block-sparse predict, zero-velocity update in Joseph
//! form, symmetric `P`. The filter holds only the covariance: after every
//! update the whole correction is fed back (velocity and attitude into the
//! navigation, parameters into the sensor compensation), so the error state
//! is zero between updates (closed loop).

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::model::{Cov, Phi11, Phi12, StateVec, DV, N, NN, NP};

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
        let s = self.p.fixed_view::<3, 3>(DV.start, DV.start) + Matrix3::identity() * r_var;
        let s_inv = s.try_inverse()?;
        let pht: SMatrix<f64, N, 3> = self.p.fixed_view::<N, 3>(0, DV.start).into_owned();
        let k = pht * s_inv;
        let dx = k * v_n_m_s;
        // (I - K H) P
        let hp = self.p.fixed_view::<3, N>(DV.start, 0).into_owned();
        let l = self.p - k * hp;
        // (I - K H) P (I - K H)^T + K R K^T
        let lh = l.fixed_view::<N, 3>(0, DV.start).into_owned();
        let p_new = l - lh * k.transpose() + (k * k.transpose()) * r_var;
        self.p = 0.5 * (p_new + p_new.transpose());
        Some(dx)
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
}
