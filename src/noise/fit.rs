//! The multi-term fit of an Allan variance curve (IEEE Std 952 annex C):
//!
//! ```text
//! AVAR(tau) = Q^2 3/tau^2 + N^2 (1/tau)(1 - T/(2 tau)) + B^2 (2 ln 2/pi) + K^2 tau/3
//! ```
//!
//! (the flicker term's factor is `(2/pi) I(tau/T)` with the averaging: see
//! [`flicker_factor`]; `2 ln 2 / pi` without.)
//!
//! Q: white (bounded) angle noise, N: angle (velocity) random walk, B: bias
//! instability (flicker), K: rate random walk. `T` is the window the phase
//! was averaged over before the Allan variance was taken (0: instantaneous
//! samples): for white rate noise the averaged phase gives exactly
//! `N^2/tau (1 - T/(2 tau))` at `tau = m T`, while bounded angle noise
//! (absorber vibration, pulse quantisation) shrinks with the averaging and
//! no longer hides N.
//!
//! Weighted least squares with each coefficient >= 0 (every subset of the
//! four terms is solved and the admissible one with the least chi-square
//! plus 10 per term other than the random walk kept: such a term must
//! improve the fit by about 3 sigma), weights
//! `clusters / (2 model^2)` re-computed from the model a few times (weights
//! from the noisy points themselves would favour the low ones).

use nalgebra::{DMatrix, DVector};

use super::allan::AllanPoint;

/// `x > 0`, false for NaN.
pub fn is_positive(x: f64) -> bool {
    x > 0.0
}

pub const TERMS: usize = 4;
/// `2 ln 2 / pi`: the flat Allan variance of flicker rate noise per B^2.
pub const FLICKER_AVAR_PER_B2: f64 = 2.0 * std::f64::consts::LN_2 / std::f64::consts::PI;

/// The four coefficients' squares, in the series' units (rate^2 s^2, rate^2 s,
/// rate^2, rate^2 / s).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct AllanTerms {
    pub q2: f64,
    pub n2: f64,
    pub b2: f64,
    pub k2: f64,
}

impl AllanTerms {
    pub fn as_array(&self) -> [f64; TERMS] {
        [self.q2, self.n2, self.b2, self.k2]
    }

    pub fn from_array(c: [f64; TERMS]) -> Self {
        Self { q2: c[0], n2: c[1], b2: c[2], k2: c[3] }
    }

    /// The model's Allan variance at `tau_s`, averaging window `window_s`.
    pub fn avar(&self, tau_s: f64, window_s: f64) -> f64 {
        let b = basis(tau_s, window_s);
        self.as_array().iter().zip(b).map(|(c, f)| c * f).sum()
    }

    /// One term alone (0 Q, 1 N, 2 B, 3 K).
    pub fn term_avar(&self, term: usize, tau_s: f64, window_s: f64) -> f64 {
        self.as_array()[term] * basis(tau_s, window_s)[term]
    }
}

pub fn basis(tau_s: f64, window_s: f64) -> [f64; TERMS] {
    let flicker = if window_s > 0.0 { flicker_factor(tau_s / window_s) } else { FLICKER_AVAR_PER_B2 };
    [3.0 / (tau_s * tau_s), (1.0 - window_s / (2.0 * tau_s)) / tau_s, flicker, tau_s / 3.0]
}

/// The Allan variance of flicker rate noise `S(f) = B^2/(2 pi f)` per B^2
/// when the phase is averaged over `T = tau / ratio` first:
/// `AVAR = 4 int S(f) sin^4(pi f tau)/(pi f tau)^2 sinc^2(pi f T) df`
/// `= (2/pi) int_0^inf sin^4(x)/x^3 (sin(x/r)/(x/r))^2 dx`, which tends to
/// `2 ln 2 / pi` as `r` grows (at r = 1 it is about 20 % lower). Simpson's
/// rule to x = 400 (the tail is below 2e-6 of the whole), cached per ratio.
pub fn flicker_factor(ratio: f64) -> f64 {
    thread_local! {
        static CACHE: std::cell::RefCell<std::collections::HashMap<u64, f64>> = Default::default();
    }
    if let Some(v) = CACHE.with(|c| c.borrow().get(&ratio.to_bits()).copied()) {
        return v;
    }
    const X_MAX: f64 = 400.0;
    const STEPS: usize = 80_000;
    let h = X_MAX / STEPS as f64;
    let f = |x: f64| {
        if x == 0.0 {
            return 0.0;
        }
        let s = x.sin();
        let u = x / ratio;
        let sinc = u.sin() / u;
        s * s * s * s / (x * x * x) * sinc * sinc
    };
    let mut sum = f(0.0) + f(X_MAX);
    for i in 1..STEPS {
        sum += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    let v = 2.0 / std::f64::consts::PI * sum * h / 3.0;
    CACHE.with(|c| c.borrow_mut().insert(ratio.to_bits(), v));
    v
}

const IRLS_ITERATIONS: usize = 6;
const TERM_PENALTY: f64 = 10.0;

/// Fit the curve; `None` when there are fewer points than one term needs.
/// `with_rrw`: whether the rate random walk term may be used (a short
/// record cannot tell it from bias instability: both only rise or stay
/// flat at its longest tau, and the fit would trade one for the other).
pub fn fit(points: &[AllanPoint], window_s: f64, with_rrw: bool) -> Option<AllanTerms> {
    let pts: Vec<&AllanPoint> =
        points.iter().filter(|p| p.avar.is_finite() && p.avar > 0.0 && p.independent_clusters > 0.0).collect();
    if pts.is_empty() {
        return None;
    }
    let mut model: Vec<f64> = pts.iter().map(|p| p.avar).collect();
    let mut best = None;
    for _ in 0..IRLS_ITERATIONS {
        let sigma: Vec<f64> =
            pts.iter().zip(&model).map(|(p, m)| m.max(1e-300) * (2.0 / p.independent_clusters).sqrt()).collect();
        let Some(c) = best_subset(&pts, &sigma, window_s, with_rrw) else { break };
        model = pts.iter().map(|p| c.avar(p.tau_s, window_s)).collect();
        if model.iter().any(|m| !is_positive(*m)) {
            break;
        }
        best = Some(c);
    }
    best
}

/// The admissible (all coefficients > 0) subset of terms with the least
/// weighted residual.
fn best_subset(pts: &[&AllanPoint], sigma: &[f64], window_s: f64, with_rrw: bool) -> Option<AllanTerms> {
    let n = pts.len();
    let mut best: Option<(f64, AllanTerms)> = None;
    for mask in 1u32..(1 << TERMS) {
        if !with_rrw && mask & (1 << 3) != 0 {
            continue;
        }
        let terms: Vec<usize> = (0..TERMS).filter(|k| mask & (1 << k) != 0).collect();
        if terms.len() > n {
            continue;
        }
        let mut a = DMatrix::<f64>::zeros(n, terms.len());
        let mut y = DVector::<f64>::zeros(n);
        for (i, p) in pts.iter().enumerate() {
            let b = basis(p.tau_s, window_s);
            for (j, &k) in terms.iter().enumerate() {
                a[(i, j)] = b[k] / sigma[i];
            }
            y[i] = p.avar / sigma[i];
        }
        // Column scaling: the terms differ by many orders of magnitude.
        let scale: Vec<f64> = (0..terms.len()).map(|j| a.column(j).norm().max(1e-300)).collect();
        for (j, s) in scale.iter().enumerate() {
            a.column_mut(j).scale_mut(1.0 / s);
        }
        let Ok(x) = a.clone().svd(true, true).solve(&y, 1e-12) else { continue };
        let mut c = [0.0; TERMS];
        let mut ok = true;
        for (j, &k) in terms.iter().enumerate() {
            let v = x[j] / scale[j];
            ok &= v.is_finite() && v > 0.0;
            c[k] = v;
        }
        if !ok {
            continue;
        }
        // A term must earn its place: with every subset free, a term the data do not need would soak up the
        // scatter of a neighbour's points (bounded angle noise taking
        // random walk at the shortest tau).
        // The random walk (term 1) is in every inertial sensor's output (an
        // RLG's quantum noise, an accelerometer's white noise): it is
        // never penalised, so a short record does not trade it away.
        let penalised = terms.iter().filter(|&&k| k != 1).count();
        let score = (&a * &x - &y).norm_squared() + TERM_PENALTY * penalised as f64;
        if best.as_ref().is_none_or(|(b, _)| score < *b) {
            best = Some((score, AllanTerms::from_array(c)));
        }
    }
    best.map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(c: AllanTerms, window_s: f64) -> Vec<AllanPoint> {
        (0..30)
            .map(|i| {
                let tau_s = window_s.max(0.01) * 2f64.powf(i as f64 * 0.4);
                // Known precisely (many clusters): every term is significant, so
                // the 10-per-term penalty never decides.
                AllanPoint { tau_s, avar: c.avar(tau_s, window_s), independent_clusters: 1e10 / tau_s }
            })
            .collect()
    }

    #[test]
    fn an_exact_curve_gives_back_its_terms() {
        let c = AllanTerms { q2: 4.0, n2: 0.0144, b2: 1e-4, k2: 1e-8 };
        let f = fit(&curve(c, 1.0), 1.0, true).unwrap();
        for (got, want) in f.as_array().iter().zip(c.as_array()) {
            assert!((got / want - 1.0).abs() < 1e-6, "{got} vs {want}");
        }
    }

    #[test]
    fn averaging_lowers_flicker_at_short_tau_only() {
        let flat = FLICKER_AVAR_PER_B2;
        assert!((flicker_factor(1e6) / flat - 1.0).abs() < 1e-4);
        let r1 = flicker_factor(1.0);
        assert!(r1 < 0.9 * flat && r1 > 0.6 * flat, "{}", r1 / flat);
        let mut last = 0.0;
        for r in [1.0, 2.0, 4.0, 16.0, 256.0] {
            let v = flicker_factor(r);
            assert!(v > last && v < flat);
            last = v;
        }
    }

    #[test]
    fn without_rrw_the_fit_uses_three_terms() {
        let c = AllanTerms { q2: 4.0, n2: 0.0144, b2: 1e-4, k2: 0.0 };
        let f = fit(&curve(c, 1.0), 1.0, false).unwrap();
        assert_eq!(f.k2, 0.0);
        assert!((f.b2 / c.b2 - 1.0).abs() < 1e-6);
    }

    #[test]
    fn an_absent_term_is_zero_not_negative() {
        let c = AllanTerms { q2: 0.0, n2: 0.0144, b2: 1e-4, k2: 0.0 };
        let f = fit(&curve(c, 1.0), 1.0, true).unwrap();
        assert_eq!(f.q2, 0.0);
        assert_eq!(f.k2, 0.0);
        assert!((f.n2 / c.n2 - 1.0).abs() < 1e-6);
    }
}
