//! The 12-parameter least-squares fit of the stage-1 model
//! `f_meas = bias + (I + dKa + Ma) f` (docs/conventions.md), `f` = the
//! specific force the table-reported attitude and local gravity imply.
//!
//! The model separates by sensing axis: accelerometer j sees
//! `f_meas_j - f_j = b_j + dk_j f_j + M_jk f_k + M_jl f_l`, four unknowns
//! with regressors `[1, f_j, f_k, f_l]`, so the fit is three independent
//! 4-parameter weighted least squares. Weights: the reading's own noise
//! (measured from the dwell's scatter) plus the table's attitude error
//! projected on that axis, `g sigma_table sqrt(1 - u_j^2)` (a vertical axis
//! does not feel a small tilt). The 1-sigma comes from the residuals: the
//! table's tilt sigma is estimated as a variance component (so that the
//! weighted residuals match their variances), and an axis whose residuals
//! are still larger than modelled has its covariance scaled up by them.

use nalgebra::{Matrix4, Vector3, Vector4};
use serde::Serialize;

use crate::result::{AccelStage1Result, Misalignment};

const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;

/// The averaged reading at one position, as the fit consumes it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Measurement {
    pub label: String,
    /// Mean measured specific force over the still part of the dwell, body axes.
    pub f_meas_m_s2: [f64; 3],
    /// 1-sigma of that mean from the dwell's own scatter.
    pub f_sigma_m_s2: [f64; 3],
    /// The body direction that points up, from the table-reported attitude.
    pub up_body: [f64; 3],
    /// Why the dwell itself is not usable (moved, too short), if so.
    pub disturbed: Option<String>,
}

/// One position's fate in the fit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PositionReport {
    pub label: String,
    /// `f_meas - model`, m/s^2 (for every position, used or not).
    pub residual_m_s2: [f64; 3],
    /// Residual over its prior 1-sigma, worst axis.
    pub standardized_residual: f64,
    pub used: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub result: AccelStage1Result,
    pub positions: Vec<PositionReport>,
    /// A posteriori standard deviation of unit weight, per sensing axis.
    pub sigma0: [f64; 3],
    /// The table's attitude error as the residuals show it (variance component).
    pub table_sigma_arcsec: f64,
    pub used: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    #[error("only {used} usable positions: the 12-parameter fit needs at least 6, with each axis both up and down")]
    TooFew { used: usize },
    #[error("the usable positions do not determine the {axis} accelerometer's parameters: add positions with the {axis} axis up and down and with the other axes up")]
    Unobservable { axis: char },
}

pub struct FitOptions {
    pub gravity_m_s2: f64,
    pub table_sigma_rad: f64,
    pub outlier_sigma: f64,
    /// Outlier rejections allowed before the fit gives up on finding them.
    pub max_rejections: usize,
}

impl FitOptions {
    pub fn new(gravity_m_s2: f64, table_sigma_arcsec: f64, outlier_sigma: f64) -> Self {
        Self { gravity_m_s2, table_sigma_rad: table_sigma_arcsec * ARCSEC_RAD, outlier_sigma, max_rejections: 4 }
    }
}

fn others(j: usize) -> (usize, usize) {
    match j {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

struct AxisFit {
    theta: Vector4<f64>,
    /// Inverse normal matrix (the covariance at unit variance factor).
    inv: Matrix4<f64>,
    chi2: f64,
    dof: f64,
}

/// Weighted LS for sensing axis `j` over the positions with `use_[i]`.
/// Regressors scaled by g (`[1, u_j, u_k, u_l]`) so the normal matrix is
/// well scaled; `theta = [b, g dk, g M_jk, g M_jl]`.
fn fit_axis(j: usize, m: &[Measurement], use_: &[bool], o: &FitOptions, tilt: f64) -> Result<AxisFit, FitError> {
    let g = o.gravity_m_s2;
    let (k, l) = others(j);
    let mut n = Matrix4::zeros();
    let mut rhs = Vector4::zeros();
    let mut unweighted = Matrix4::zeros();
    let mut count = 0usize;
    for (mi, &u) in m.iter().zip(use_) {
        if !u {
            continue;
        }
        let up = Vector3::from(mi.up_body);
        let h = Vector4::new(1.0, up[j], up[k], up[l]);
        let y = mi.f_meas_m_s2[j] - g * up[j];
        let w = 1.0 / variance(mi, j, o, tilt);
        n += h * h.transpose() * w;
        rhs += h * (w * y);
        unweighted += h * h.transpose();
        count += 1;
    }
    let axis = ['x', 'y', 'z'][j];
    if count < 6 {
        return Err(FitError::TooFew { used: count });
    }
    // Geometry check on the unweighted design: every regressor must vary.
    let eig = (unweighted / count as f64).symmetric_eigenvalues();
    if eig.min() < 1e-3 {
        return Err(FitError::Unobservable { axis });
    }
    let inv = n.try_inverse().ok_or(FitError::Unobservable { axis })?;
    let theta = inv * rhs;
    let mut chi2 = 0.0;
    for (mi, &u) in m.iter().zip(use_) {
        if u {
            let r = residual(j, mi, &theta, g);
            chi2 += r * r / variance(mi, j, o, tilt);
        }
    }
    Ok(AxisFit { theta, inv, chi2, dof: (count - 4).max(1) as f64 })
}

fn fit_all(m: &[Measurement], use_: &[bool], o: &FitOptions, tilt: f64) -> Result<[AxisFit; 3], FitError> {
    Ok([fit_axis(0, m, use_, o, tilt)?, fit_axis(1, m, use_, o, tilt)?, fit_axis(2, m, use_, o, tilt)?])
}

/// The table's attitude error is a variance component of its own: find the
/// tilt sigma (rad, at most the configured bound) that makes the weighted
/// residuals consistent with their variances (joint chi^2 / dof = 1), by
/// bisection. 0 when the accelerometer noise alone explains the residuals.
fn table_tilt(m: &[Measurement], use_: &[bool], o: &FitOptions) -> Result<f64, FitError> {
    let ratio = |t: f64| -> Result<f64, FitError> {
        let f = fit_all(m, use_, o, t)?;
        Ok(f.iter().map(|a| a.chi2).sum::<f64>() / f.iter().map(|a| a.dof).sum::<f64>())
    };
    let hi = o.table_sigma_rad;
    if hi <= 0.0 || ratio(0.0)? <= 1.0 {
        return Ok(0.0);
    }
    if ratio(hi)? >= 1.0 {
        return Ok(hi);
    }
    let (mut lo, mut up) = (0.0, hi);
    for _ in 0..40 {
        let mid = 0.5 * (lo + up);
        if ratio(mid)? > 1.0 {
            lo = mid;
        } else {
            up = mid;
        }
    }
    Ok(0.5 * (lo + up))
}

fn variance(mi: &Measurement, j: usize, o: &FitOptions, tilt_rad: f64) -> f64 {
    let u = mi.up_body[j];
    let tilt = o.gravity_m_s2 * tilt_rad;
    // A floor keeps a dwell whose scatter happened to be tiny from dominating.
    let s = mi.f_sigma_m_s2[j].max(1e-7);
    s * s + tilt * tilt * (1.0 - u * u).max(0.0)
}

fn residual(j: usize, mi: &Measurement, theta: &Vector4<f64>, g: f64) -> f64 {
    let (k, l) = others(j);
    let up = Vector3::from(mi.up_body);
    let h = Vector4::new(1.0, up[j], up[k], up[l]);
    mi.f_meas_m_s2[j] - g * up[j] - h.dot(theta)
}

/// Fit, rejecting outliers one at a time (the worst first) while any
/// standardised residual exceeds `outlier_sigma`.
pub fn fit(m: &[Measurement], o: &FitOptions) -> Result<Fit, FitError> {
    let mut use_: Vec<bool> = m.iter().map(|mi| mi.disturbed.is_none()).collect();
    let mut reasons: Vec<Option<String>> = m.iter().map(|mi| mi.disturbed.clone()).collect();
    let mut rejections = 0;
    loop {
        let tilt = table_tilt(m, &use_, o)?;
        let fits = fit_all(m, &use_, o, tilt)?;
        let z: Vec<(f64, [f64; 3])> = m
            .iter()
            .map(|mi| {
                let r = [0, 1, 2].map(|j| residual(j, mi, &fits[j].theta, o.gravity_m_s2));
                let zmax = (0..3).map(|j| r[j].abs() / variance(mi, j, o, tilt).sqrt()).fold(0.0, f64::max);
                (zmax, r)
            })
            .collect();
        let worst = (0..m.len())
            .filter(|&i| use_[i])
            .max_by(|&a, &b| z[a].0.total_cmp(&z[b].0))
            .filter(|&i| z[i].0 > o.outlier_sigma);
        if let (Some(i), true) = (worst, rejections < o.max_rejections) {
            use_[i] = false;
            reasons[i] = Some(format!(
                "residual outlier: {:.1} sigma (table fault, wrong reported attitude, or the unit moved)",
                z[i].0
            ));
            rejections += 1;
            continue;
        }
        let g = o.gravity_m_s2;
        let mut r = AccelStage1Result::default();
        let mut mis = [0.0; 6];
        let mut mis_sigma = [0.0; 6];
        let mut sigma0 = [0.0; 3];
        for (j, f) in fits.iter().enumerate() {
            // Never claim better than the variances said; inflate when the
            // residuals say worse (an axis with more scatter than modelled).
            let s0sq = f.chi2 / f.dof;
            sigma0[j] = s0sq.sqrt();
            let factor = s0sq.max(1.0);
            let sd = |i: usize| (f.inv[(i, i)] * factor).max(0.0).sqrt();
            r.bias_m_s2[j] = f.theta[0];
            r.bias_sigma_m_s2[j] = sd(0);
            r.scale_factor_ppm[j] = f.theta[1] / g * 1e6;
            r.scale_factor_sigma_ppm[j] = sd(1) / g * 1e6;
            // Misalignment keys in row order: xy xz | yx yz | zx zy.
            for (c, slot) in [(2usize, 0usize), (3, 1)] {
                mis[2 * j + slot] = f.theta[c] / g / ARCSEC_RAD;
                mis_sigma[2 * j + slot] = sd(c) / g / ARCSEC_RAD;
            }
        }
        r.misalignment_arcsec = Misalignment::from_array(mis);
        r.misalignment_sigma_arcsec = Misalignment::from_array(mis_sigma);
        let positions = m
            .iter()
            .enumerate()
            .map(|(i, mi)| PositionReport {
                label: mi.label.clone(),
                residual_m_s2: z[i].1,
                standardized_residual: z[i].0,
                used: use_[i],
                reason: reasons[i].clone(),
            })
            .collect();
        return Ok(Fit {
            result: r,
            positions,
            sigma0,
            table_sigma_arcsec: tilt / ARCSEC_RAD,
            used: use_.iter().filter(|u| **u).count(),
        });
    }
}

#[cfg(test)]
mod geometry_check {
    use nalgebra::{Matrix4, Vector4};

    /// The geometry check's matrix for a set of "up" directions, as `fit_axis` builds it.
    fn design(ups: &[[f64; 3]]) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        for u in ups {
            let h = Vector4::new(1.0, u[0], u[1], u[2]);
            m += h * h.transpose();
        }
        m / ups.len() as f64
    }

    /// `symmetric_eigenvalues` (nalgebra 0.34.2 fixed its 2x2-deflation
    /// case, nalgebra#1210) against the SVD, a separate algorithm: for a
    /// symmetric positive semidefinite matrix the two sets are equal.
    #[test]
    fn smallest_eigenvalue_matches_the_svd() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let cases: Vec<Vec<[f64; 3]>> = vec![
            // The six faces: every regressor varies.
            vec![[1., 0., 0.], [-1., 0., 0.], [0., 1., 0.], [0., -1., 0.], [0., 0., 1.], [0., 0., -1.]],
            // Only z up and down: x and y never vary (singular).
            vec![[0., 0., 1.], [0., 0., -1.], [0., 0., 1.], [0., 0., -1.], [0., 0., 1.], [0., 0., -1.]],
            // Four faces and two diagonals in the x-y plane: z never varies.
            vec![[1., 0., 0.], [-1., 0., 0.], [0., 1., 0.], [0., -1., 0.], [s, s, 0.], [-s, -s, 0.]],
            // Tilted twelve-position set.
            (0..12)
                .map(|i| {
                    let a = i as f64 * 0.9 + 0.3;
                    let b = (i as f64 * 1.7).sin() * 1.2;
                    [b.cos() * a.cos(), b.cos() * a.sin(), b.sin()]
                })
                .collect(),
        ];
        for (n, ups) in cases.iter().enumerate() {
            let m = design(ups);
            let eig = m.symmetric_eigenvalues();
            let mut e: Vec<f64> = eig.iter().copied().collect();
            let mut sv: Vec<f64> = m.svd(false, false).singular_values.iter().copied().collect();
            e.sort_by(f64::total_cmp);
            sv.sort_by(f64::total_cmp);
            for (a, b) in e.iter().zip(&sv) {
                assert!((a.max(0.0) - b).abs() < 1e-12, "case {n}: eigenvalues {e:?}, singular values {sv:?}");
            }
            let trace: f64 = e.iter().sum();
            assert!((trace - m.trace()).abs() < 1e-12, "case {n}");
        }
        // The check's verdicts: the six faces pass, the degenerate sets fail.
        let min = |k: usize| design(&cases[k]).symmetric_eigenvalues().min();
        assert!(min(0) > 1e-3 && min(3) > 1e-3);
        assert!(min(1) < 1e-3 && min(2) < 1e-3);
    }
}
