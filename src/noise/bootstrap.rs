//! Confidence intervals of the fitted noise terms by parametric bootstrap:
//! records of the same stretch lengths are synthesised from the fitted
//! terms themselves, put through the same averaging, Allan variance and fit,
//! and the spread of what comes back is the interval. This is how the
//! number of independent clusters at each tau, their correlation across
//! overlapping tau and the non-negative fit all reach the interval, which
//! per-point error bars alone would not give.
//!
//! A term found with coefficient `c` gets `[c / r_hi, c / r_lo]`, `r` the
//! bootstrap's estimate over its truth at the interval's quantiles (the
//! ratio is nearly free of `c`: every term scales). A term the fit does not
//! find (0) gets `[0, u]`, `u` the level-quantile of what the bootstrap
//! estimates for it.
//!
//! Deterministic: a fixed seed per triad and replica.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use station_drivers::sim::flicker::FlickerBias;

use super::allan::overlapping_avar;
use super::fit::{fit, AllanTerms, TERMS};

/// Sub-steps per averaging window for the low-frequency terms (flicker,
/// rate random walk); the white rate term is drawn exactly per window.
const SUB_STEPS: usize = 5;

/// Per term (Q, N, B, K): `(low, high)` of the coefficient itself (not
/// squared); `high` is infinite when the record cannot bound it.
pub type TermIntervals = [(f64, f64); TERMS];

pub struct BootstrapSpec<'a> {
    /// Averaged points per still stretch.
    pub stretch_windows: &'a [usize],
    pub window_s: f64,
    pub sizes: &'a [usize],
    pub runs: u32,
    pub confidence: f64,
    pub seed: u64,
    /// Whether the fit may use the rate random walk term.
    pub with_rrw: bool,
}

/// One synthetic triad record: per stretch, per axis, the averaged phase.
pub fn synthesise(
    terms: &[AllanTerms; 3],
    spec: &BootstrapSpec,
    rng: &mut ChaCha8Rng,
    seed: u64,
) -> Vec<[Vec<f64>; 3]> {
    let t = spec.window_s;
    let h = t / SUB_STEPS as f64;
    let any_flicker = terms.iter().any(|c| c.b2 > 0.0);
    spec.stretch_windows
        .iter()
        .enumerate()
        .map(|(si, &n)| {
            let mut flicker = any_flicker.then(|| FlickerBias::new(1.0, h, seed, si as u64));
            let mut out: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
            let mut white = [0.0f64; 3];
            let mut low = [0.0f64; 3];
            let mut rrw = [0.0f64; 3];
            let (q, nn, b, k): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) = (
                terms.iter().map(|c| c.q2.sqrt()).collect(),
                terms.iter().map(|c| c.n2.sqrt()).collect(),
                terms.iter().map(|c| c.b2.sqrt()).collect(),
                terms.iter().map(|c| c.k2.sqrt()).collect(),
            );
            for _ in 0..n {
                let mut low_mean = [0.0f64; 3];
                for _ in 0..SUB_STEPS {
                    let f = flicker.as_mut().map(|f| f.next_bias());
                    for a in 0..3 {
                        let before = low[a];
                        let rate = f.map_or(0.0, |f| f[a] * b[a]) + rrw[a];
                        low[a] += rate * h;
                        low_mean[a] += 0.5 * (before + low[a]) / SUB_STEPS as f64;
                        if k[a] > 0.0 {
                            rrw[a] += k[a] * h.sqrt() * rng.sample::<f64, _>(StandardNormal);
                        }
                    }
                }
                for a in 0..3 {
                    // Brownian motion over the window: its end, and its mean given
                    // the end (mean = end/2 + sqrt(T/12) n, exactly).
                    let start = white[a];
                    let step = nn[a] * t.sqrt() * rng.sample::<f64, _>(StandardNormal);
                    white[a] = start + step;
                    let mean = start + 0.5 * step + nn[a] * (t / 12.0).sqrt() * rng.sample::<f64, _>(StandardNormal);
                    let angle = q[a] * rng.sample::<f64, _>(StandardNormal);
                    out[a].push(mean + low_mean[a] + angle);
                }
            }
            out
        })
        .collect()
}

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = p.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (i, frac) = (x.floor() as usize, x - x.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] * (1.0 - frac) + sorted[j] * frac
}

/// The intervals of each axis's four terms.
pub fn intervals(terms: &[AllanTerms; 3], spec: &BootstrapSpec) -> [TermIntervals; 3] {
    // estimates[axis][term] over the replicas: the coefficient, not squared.
    let mut estimates: [[Vec<f64>; TERMS]; 3] = Default::default();
    for run in 0..spec.runs {
        let seed = spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ run as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let record = synthesise(terms, spec, &mut rng, seed);
        for a in 0..3 {
            let stretches: Vec<&[f64]> = record.iter().map(|s| s[a].as_slice()).collect();
            let pts = overlapping_avar(&stretches, spec.window_s, spec.sizes);
            let f = fit(&pts, spec.window_s, spec.with_rrw).unwrap_or_default().as_array();
            for t in 0..TERMS {
                estimates[a][t].push(f[t].sqrt());
            }
        }
    }
    let lo_p = 0.5 * (1.0 - spec.confidence);
    let hi_p = 0.5 * (1.0 + spec.confidence);
    std::array::from_fn(|a| {
        let truth = terms[a].as_array();
        std::array::from_fn(|t| {
            let c = truth[t].sqrt();
            let mut e = estimates[a][t].clone();
            if c > 0.0 {
                let mut r: Vec<f64> = e.iter().map(|x| x / c).collect();
                r.sort_by(f64::total_cmp);
                let (r_lo, r_hi) = (quantile(&r, lo_p), quantile(&r, hi_p));
                let high = if r_lo > 0.0 { c / r_lo } else { f64::INFINITY };
                (c / r_hi.max(f64::MIN_POSITIVE), high)
            } else {
                e.sort_by(f64::total_cmp);
                (0.0, quantile(&e, spec.confidence))
            }
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_bracket_the_terms_and_shrink_with_record_length() {
        let c = AllanTerms { q2: 1e-2, n2: 0.0144, b2: 4e-4, k2: 0.0 };
        let terms = [c; 3];
        let run = |windows: usize| {
            let sizes = super::super::allan::cluster_sizes(&[windows], 3.0);
            let spec = BootstrapSpec {
                stretch_windows: &[windows],
                window_s: 1.0,
                sizes: &sizes,
                runs: 60,
                confidence: 0.95,
                seed: 5,
                with_rrw: true,
            };
            intervals(&terms, &spec)
        };
        let short = run(1800);
        let long = run(7200);
        for a in 0..3 {
            let n = c.n2.sqrt();
            assert!(short[a][1].0 < n && n < short[a][1].1, "{:?}", short[a][1]);
            let w = |i: (f64, f64)| (i.1 - i.0) / n;
            assert!(w(long[a][1]) < 0.75 * w(short[a][1]), "{:?} vs {:?}", long[a][1], short[a][1]);
            assert_eq!(short[a][3].0, 0.0, "an absent term has 0 as its lower end");
        }
    }
}
