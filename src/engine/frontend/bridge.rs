//! Bridging lost samples from the data around the gap.
//!
//! A lost 2 kHz frame takes its increment with it: the slow motion in that
//! half millisecond and, on a dithered RLG, the dither's motion (up to
//! hundreds of arcsec). Both are smooth across a short gap, and the samples
//! on either side show them, so the missing counts are reconstructed from a
//! local model fitted to the received samples before *and after* the gap
//! (the front-end holds the gap open until enough samples after it arrive).
//!
//! Per channel the model is the cumulative count (the counter's own angle or
//! velocity, exact up to its quantisation), with one offset per side
//! (`a_pre`: the cumulative is zero at the end of the last sample before the
//! gap; `a_post`: zero at the end of the last missing sample), so the missing
//! total is `a_pre - a_post`:
//!
//! - [`poly_bridge`]: `S(t) = a_side + b1 t + b2 t^2 + b3 t^3` on 12 samples
//!   (at least the gap's length) each side: slow motion and absorber sway
//!   are locally cubic. Accelerometers, and gyros whose dither the unit
//!   strips itself (CAN) with too little history or too long a gap.
//! - a gyro with at least [`STATIONARY_MIN_HISTORY`] samples before the
//!   gap (and a window of at most 0.2 s, the front-end decides):
//!   [`stationary_bridge`], universal kriging on the increments (drift: a
//!   quadratic rate and, on a dithered gyro, the dither sinusoid; the rest
//!   a stationary process whose autocovariance is measured on the history
//!   before the gap), so the absorber sway and the counter's quantisation
//!   are predicted across the gap from both sides rather than smoothed;
//! - otherwise, a dithered gyro: first the dither sinusoid `A cos 2 pi f t + B sin 2 pi f t`
//!   at the frequency [`dither_frequency_hz`] measured on the stream, fitted
//!   on the longer window beside a degree-7 polynomial (where the two are
//!   well separated); then the sinusoid is removed and the rest bridged by
//!   [`poly_bridge`].
//!
//! The variance of the total is the least-squares variance with the fit's
//! own residual scatter (never below the counter's quantisation), plus the
//! square of the disagreement with a model one degree lower or two higher
//! (what the data cannot tell), plus, for a dithered gyro, the sinusoid's
//! own uncertainty across the gap: the data, not a setting, say how well
//! the gap is known.

use nalgebra::{DMatrix, DVector};

/// The received samples around one gap, one channel: cumulative counts at
/// the end of each sample, relative to the gap edges (see the module text).
#[derive(Debug, Clone, Default)]
pub struct Side {
    /// Sample end times relative to the gap's midpoint, s.
    pub t_s: Vec<f64>,
    pub cum: Vec<f64>,
}

/// The reconstructed gap of one channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelBridge {
    /// Whole counts for each missing sample (they sum to the rounded total).
    pub counts: Vec<i64>,
    /// Variance of the missing total, counts^2.
    pub var_counts2: f64,
    /// The prediction's total less the whole counts' sum (within half a
    /// count): the front-end adds it to the next increment, so the total
    /// carried on is the unrounded prediction.
    pub fraction: f64,
}

/// The dither frequency of one gyro from a long stretch of its counts
/// (`counts[k]`, sample rate `fs_hz`): the peak of the periodogram of the
/// detrended increments in the band, refined by golden section. For a
/// sinusoid in white noise this is the maximum-likelihood frequency; with
/// the dither hundreds of counts above the quantisation it is good to a
/// small fraction of a hertz over half a second.
pub fn dither_frequency_hz(counts: &[i64], fs_hz: f64, band_hz: (f64, f64)) -> Option<f64> {
    let n = counts.len();
    if n < 64 {
        return None;
    }
    // Remove the motion: a straight line through the increments.
    let nf = n as f64;
    let xm = 0.5 * (nf - 1.0);
    let ym = counts.iter().map(|&c| c as f64).sum::<f64>() / nf;
    let sxy: f64 = counts.iter().enumerate().map(|(k, &c)| (k as f64 - xm) * (c as f64 - ym)).sum();
    let sxx: f64 = (0..n).map(|k| (k as f64 - xm).powi(2)).sum();
    let slope = sxy / sxx;
    let y: Vec<f64> = counts.iter().enumerate().map(|(k, &c)| c as f64 - ym - slope * (k as f64 - xm)).collect();
    let power = |f: f64| {
        let w = std::f64::consts::TAU * f / fs_hz;
        let (cw, sw) = (w.cos(), w.sin());
        let (mut re, mut im, mut c, mut s) = (0.0, 0.0, 1.0, 0.0);
        for v in &y {
            re += v * c;
            im += v * s;
            (c, s) = (c * cw - s * sw, s * cw + c * sw);
        }
        re * re + im * im
    };
    let (lo, hi) = (band_hz.0.max(1.0), band_hz.1.min(0.5 * fs_hz - 1.0));
    if hi <= lo {
        return None;
    }
    let step = 0.25 * fs_hz / nf;
    let (mut best_f, mut best_p) = (lo, f64::NEG_INFINITY);
    let mut f = lo;
    while f <= hi {
        let p = power(f);
        if p > best_p {
            (best_f, best_p) = (f, p);
        }
        f += step;
    }
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = ((best_f - step).max(lo), (best_f + step).min(hi));
    let (mut x1, mut x2) = (b - g * (b - a), a + g * (b - a));
    let (mut p1, mut p2) = (power(x1), power(x2));
    for _ in 0..40 {
        if p1 > p2 {
            b = x2;
            (x2, p2) = (x1, p1);
            x1 = b - g * (b - a);
            p1 = power(x1);
        } else {
            a = x1;
            (x1, p1) = (x2, p2);
            x2 = a + g * (b - a);
            p2 = power(x2);
        }
    }
    let f = 0.5 * (a + b);
    f.is_finite().then_some(f)
}

const POLY: usize = 3;
/// The dither's sinusoid is fitted on the long window beside a polynomial
/// of this degree (slow motion and absorber sway over tens of ms); the gap
/// itself is then bridged on the short window by the cubic.
const DITHER_FIT_DEGREE: usize = 7;
/// Samples each side for the short (cubic) fit.
pub const SHORT_SIDE: usize = 12;

struct Fit {
    rss: f64,
    n: usize,
    p: usize,
    beta: DVector<f64>,
    cov_unscaled: DMatrix<f64>,
}

/// Column `k` of the design row at time `t` (after the two offsets).
fn basis(t: f64, scale: f64, degree: usize, f_hz: Option<f64>, out: &mut [f64]) {
    let x = t / scale;
    let mut xp = 1.0;
    for o in out.iter_mut().take(degree) {
        xp *= x;
        *o = xp;
    }
    if let Some(f) = f_hz {
        let w = std::f64::consts::TAU * f * t;
        out[degree] = w.cos();
        out[degree + 1] = w.sin();
    }
}

fn fit_degree(pre: &Side, post: &Side, scale: f64, degree: usize, f_hz: Option<f64>) -> Option<Fit> {
    let p = 2 + degree + if f_hz.is_some() { 2 } else { 0 };
    let n = pre.t_s.len() + post.t_s.len();
    if n <= p {
        return None;
    }
    let mut ata = DMatrix::<f64>::zeros(p, p);
    let mut atb = DVector::<f64>::zeros(p);
    let mut row = vec![0.0; p];
    let mut yy = 0.0;
    for (side, (ts, ys)) in [(0usize, (&pre.t_s, &pre.cum)), (1, (&post.t_s, &post.cum))] {
        for (&t, &y) in ts.iter().zip(ys.iter()) {
            row[0] = if side == 0 { 1.0 } else { 0.0 };
            row[1] = if side == 1 { 1.0 } else { 0.0 };
            basis(t, scale, degree, f_hz, &mut row[2..]);
            for i in 0..p {
                atb[i] += row[i] * y;
                for j in i..p {
                    ata[(i, j)] += row[i] * row[j];
                }
            }
            yy += y * y;
        }
    }
    for i in 0..p {
        for j in 0..i {
            ata[(i, j)] = ata[(j, i)];
        }
    }
    let chol = ata.clone().cholesky()?;
    let beta = chol.solve(&atb);
    // rss = y'y - beta' A'b (normal equations); guard the cancellation.
    let rss = (yy - beta.dot(&atb)).max(0.0);
    let cov_unscaled = chol.inverse();
    if !beta.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(Fit { rss, n, p, beta, cov_unscaled })
}

/// Fit one channel and reconstruct its `gap_t_s.len()` missing samples,
/// whose end times (relative to the gap midpoint) are `gap_t_s`;
/// `dither_hz`: the gyro's dither frequency, when its counts carry dither.
pub fn bridge_channel(pre: &Side, post: &Side, gap_t_s: &[f64], dither_hz: Option<f64>) -> Option<ChannelBridge> {
    match dither_hz {
        None => poly_bridge(pre, post, gap_t_s, OrderCheck::BothWays, |_| 0.0),
        Some(f) => dither_bridge(pre, post, gap_t_s, f),
    }
}

/// Which other model orders the cubic is checked against (their
/// disagreement with it counts as variance). Measured with
/// `examples/bridge_study.rs` (rms error/sigma of the bridged totals near 1
/// is honest): a velocity channel needs both ways (with the higher order
/// alone 1.16 at one lost sample, 1.83 at 100); a dither-stripped gyro the
/// higher only (both ways 0.72-0.58: twice the variance it has).
#[derive(Debug, Clone, Copy)]
enum OrderCheck {
    Higher,
    BothWays,
}

/// The cubic bridge on the last / first `max(SHORT_SIDE, gap)` points of
/// each side. `sine(t)` (already removed from the sides) is added back to
/// the in-gap cumulative.
fn poly_bridge(
    pre: &Side,
    post: &Side,
    gap_t_s: &[f64],
    check: OrderCheck,
    sine: impl Fn(f64) -> f64,
) -> Option<ChannelBridge> {
    let k = SHORT_SIDE.max(gap_t_s.len());
    let (pre, post) = (part(pre, k, true), part(post, k, false));
    let scale = 0.5 * (post.t_s.last()? - pre.t_s.first()?).abs().max(1e-6);
    let best = fit_degree(&pre, &post, scale, POLY, None)?;
    let dof = (best.n - best.p).max(1) as f64;
    // The scatter is at least the counter's own quantisation (1/12 count^2).
    let s2 = (best.rss / dof).max(1.0 / 12.0);
    let c = &best.cov_unscaled;
    let total = best.beta[0] - best.beta[1];
    // What the data cannot tell: how much the total depends on the model's
    // order (a higher one: what the cubic misses; a lower one: what it may
    // invent from noise), counted in full.
    let alt_sq = |degree: usize| {
        fit_degree(&pre, &post, scale, degree, None).map_or(0.0, |alt| (alt.beta[0] - alt.beta[1] - total).powi(2))
    };
    let order = match check {
        OrderCheck::Higher => alt_sq(POLY + 2),
        OrderCheck::BothWays => alt_sq(POLY + 2).max(alt_sq(POLY - 1)),
    };
    let var = s2 * (c[(0, 0)] + c[(1, 1)] - 2.0 * c[(0, 1)]) + order;
    if !(total.is_finite() && var.is_finite()) || total.abs() > 1e15 {
        return None;
    }
    // The cumulative at the end of each missing sample, from the pre side's model.
    let counts = distribute(gap_t_s, total, |t| {
        let mut row = vec![0.0; best.p];
        basis(t, scale, POLY, None, &mut row[2..]);
        best.beta[0] + (2..best.p).map(|i| row[i] * best.beta[i]).sum::<f64>() + sine(t)
    });
    Some(ChannelBridge { counts, var_counts2: var, fraction: total - total.round() })
}

/// A dithered gyro: the sinusoid from the long window (where it is well
/// separated from a degree-7 polynomial), then [`poly_bridge`] on the rest.
fn dither_bridge(pre: &Side, post: &Side, gap_t_s: &[f64], f: f64) -> Option<ChannelBridge> {
    let scale = 0.5 * (post.t_s.last()? - pre.t_s.first()?).abs().max(1e-6);
    let long = fit_degree(pre, post, scale, DITHER_FIT_DEGREE, Some(f))?;
    let (ia, ib) = (2 + DITHER_FIT_DEGREE, 3 + DITHER_FIT_DEGREE);
    let (a, b) = (long.beta[ia], long.beta[ib]);
    let w = std::f64::consts::TAU * f;
    let sine = |t: f64| a * (w * t).cos() + b * (w * t).sin();
    let strip =
        |s: &Side| Side { t_s: s.t_s.clone(), cum: s.t_s.iter().zip(&s.cum).map(|(t, y)| y - sine(*t)).collect() };
    let mut bridge = poly_bridge(&strip(pre), &strip(post), gap_t_s, OrderCheck::Higher, sine)?;
    // The sinusoid's own uncertainty across the gap edges.
    let (t0, t1) = (*pre.t_s.last()?, *gap_t_s.last()?);
    let s2 = (long.rss / (long.n - long.p).max(1) as f64).max(1.0 / 12.0);
    let g = [(w * t1).cos() - (w * t0).cos(), (w * t1).sin() - (w * t0).sin()];
    let c = &long.cov_unscaled;
    bridge.var_counts2 +=
        s2 * (g[0] * g[0] * c[(ia, ia)] + 2.0 * g[0] * g[1] * c[(ia, ib)] + g[1] * g[1] * c[(ib, ib)]);
    Some(bridge)
}

/// The dithered gyro's bridge as a stationary process (universal kriging
/// on the increments). Per sample the increment is a drift (a quadratic
/// rate over the local window, plus the dither sinusoid's increment at the
/// measured `dither_hz`) plus a zero-mean stationary rest: absorber sway,
/// and the counter's quantisation, which is white on the cumulative and so
/// a first difference (lag-1 correlation -1/2) on the increments. The
/// rest's autocovariance is measured on `history` (the increments of up to
/// half a second before the gap, a cubic rate and the sinusoid removed);
/// the missing total is its best linear unbiased prediction from `pre_p`
/// samples before and the `post` samples after, and its variance (the
/// kriging variance, drift uncertainty included) is what the data say the
/// gap is known to. `history` ends with the last sample before the gap;
/// `post` starts with the first after it; samples are `1 / fs_hz` apart.
pub fn stationary_bridge(
    history: &[f64],
    pre_p: usize,
    post: &[f64],
    missing: usize,
    fs_hz: f64,
    dither_hz: Option<f64>,
) -> Option<ChannelBridge> {
    let m = missing;
    let (pp, qp) = (pre_p.min(history.len()), post.len());
    if m == 0 || pp < 4 || qp < 4 {
        return None;
    }
    let lag_max = pp + m + qp;
    let n_hist = history.len();
    if n_hist < STATIONARY_MIN_HISTORY.max(2 * lag_max) {
        return None;
    }
    let w = dither_hz.map(|f| std::f64::consts::TAU * f / fs_hz);
    // cos and sin of `w i` at the whole sample indices `i` from the
    // history's first to the window's last: each sample's increment of the
    // sinusoid is the difference of two neighbours, so each is computed once.
    let (i_lo, i_hi) = (-(n_hist as i64), (m + qp) as i64);
    let trig: Vec<(f64, f64)> = match w {
        Some(w) => (i_lo..=i_hi).map(|i| (w * i as f64).sin_cos()).map(|(s, c)| (c, s)).collect(),
        None => Vec::new(),
    };
    // The sinusoid's increment over sample `i` (index in samples, gap at 0..m).
    let sine_cols = |i: f64| -> [f64; 2] {
        if trig.is_empty() {
            return [0.0; 2];
        }
        let k = (i as i64 - i_lo) as usize;
        let ((ca, sa), (cb, sb)) = (trig[k + 1], trig[k]);
        [ca - cb, sa - sb]
    };
    let n_sine = if w.is_some() { 2 } else { 0 };
    // 1. The rest of the history: least squares on a cubic rate and the sinusoid.
    let hist_first = -(n_hist as f64);
    let half = 0.5 * n_hist as f64;
    let q_h = 4 + n_sine;
    let mut ata = DMatrix::<f64>::zeros(q_h, q_h);
    let mut atb = DVector::<f64>::zeros(q_h);
    let mut rows: Vec<[f64; 6]> = Vec::with_capacity(n_hist);
    for (k, &y) in history.iter().enumerate() {
        let i = hist_first + k as f64;
        let x = (i + half) / half;
        let [s0, s1] = sine_cols(i);
        let row = [1.0, x, x * x, x * x * x, s0, s1];
        for a in 0..q_h {
            atb[a] += row[a] * y;
            for b in 0..q_h {
                ata[(a, b)] += row[a] * row[b];
            }
        }
        rows.push(row);
    }
    let beta = ata.cholesky()?.solve(&atb);
    let resid: Vec<f64> = history
        .iter()
        .zip(&rows)
        .map(|(y, row)| y - row[..q_h].iter().zip(beta.iter()).map(|(a, b)| a * b).sum::<f64>())
        .collect();
    // 2. Its autocovariance (biased, so positive semi-definite).
    let gamma = autocovariance(&resid, lag_max);
    let g = |a: f64, b: f64| gamma[(a - b).abs() as usize];
    // 3. Kriging: observations at -pp..-1 and m..m+qp-1, targets 0..m-1.
    let obs_i: Vec<f64> = (0..pp).map(|k| -((pp - k) as f64)).chain((0..qp).map(|k| (m + k) as f64)).collect();
    let obs_y: Vec<f64> = history[n_hist - pp..].iter().chain(post.iter()).copied().collect();
    let n = obs_i.len();
    let centre = 0.5 * (m as f64 - 1.0);
    let scale = 0.5 * (obs_i[n - 1] - obs_i[0]).max(1.0);
    let q = 3 + n_sine;
    let drift = |i: f64| -> Vec<f64> {
        let x = (i - centre) / scale;
        let mut r = vec![1.0, x, x * x];
        if n_sine > 0 {
            r.extend_from_slice(&sine_cols(i));
        }
        r
    };
    let sigma = DMatrix::<f64>::from_fn(n, n, |a, b| g(obs_i[a], obs_i[b]));
    let chol = sigma.cholesky()?;
    let f_obs = DMatrix::<f64>::from_fn(n, q, |a, c| drift(obs_i[a])[c]);
    // Per target sample j: covariance with the observations and drift row.
    let c_og = DMatrix::<f64>::from_fn(n, m, |a, j| g(obs_i[a], j as f64));
    let f_g = DMatrix::<f64>::from_fn(q, m, |c, j| drift(j as f64)[c]);
    let k_f = chol.solve(&f_obs); // Sigma^-1 F
    let k_c = chol.solve(&c_og); // Sigma^-1 c
    let ftkf = f_obs.transpose() * &k_f;
    let ftkf_chol = ftkf.cholesky()?;
    let resid_drift = &f_g - f_obs.transpose() * &k_c; // q x m
    let lambda = ftkf_chol.solve(&resid_drift);
    let weights = &k_c + &k_f * &lambda; // n x m
    let y = DVector::from_vec(obs_y);
    let pred = weights.transpose() * &y; // per gap sample
                                         // Variance of the total: sum over targets j, j'.
    let ones = DVector::<f64>::from_element(m, 1.0);
    let c_tot = &c_og * &ones;
    let r_tot = &resid_drift * &ones;
    let mut c_ss = 0.0;
    for j in 0..m {
        for k in 0..m {
            c_ss += g(j as f64, k as f64);
        }
    }
    let var = c_ss - c_tot.dot(&chol.solve(&c_tot)) + r_tot.dot(&ftkf_chol.solve(&r_tot));
    let total: f64 = pred.iter().sum();
    if !(total.is_finite() && var.is_finite() && var > 0.0) || total.abs() > 1e15 {
        return None;
    }
    let mut cum = 0.0;
    let cum_at: Vec<f64> = pred
        .iter()
        .map(|v| {
            cum += v;
            cum
        })
        .collect();
    let counts = distribute_index(&cum_at, total);
    Some(ChannelBridge { counts, var_counts2: var, fraction: total - total.round() })
}

/// `gamma[h] = sum_k r[k] r[k + h] / n` for `h < lags` (the biased
/// estimate). Four lags per pass over `r`, each summed in the order of
/// `k` on its own accumulator: the sums are the plain loop's, bit for bit,
/// without its one-add-at-a-time latency.
fn autocovariance(r: &[f64], lags: usize) -> Vec<f64> {
    let n = r.len();
    let lags = lags.min(n);
    let mut gamma = vec![0.0; lags];
    let mut h = 0;
    while h + 4 <= lags {
        let mut acc = [-0.0f64; 4];
        // Every lag of the four has terms for k < n - h - 3.
        let common = n.saturating_sub(h + 3);
        let (r0, r1, r2, r3) = (&r[h..h + common], &r[h + 1..h + 1 + common], &r[h + 2..h + 2 + common], &r[h + 3..]);
        for ((((a, b0), b1), b2), b3) in r[..common].iter().zip(r0).zip(r1).zip(r2).zip(r3) {
            acc[0] += a * b0;
            acc[1] += a * b1;
            acc[2] += a * b2;
            acc[3] += a * b3;
        }
        for (j, acc_j) in acc.iter_mut().enumerate() {
            for k in common..n.saturating_sub(h + j) {
                *acc_j += r[k] * r[k + h + j];
            }
        }
        for j in 0..4 {
            gamma[h + j] = acc[j] / n as f64;
        }
        h += 4;
    }
    for (hh, g) in gamma.iter_mut().enumerate().skip(h) {
        *g = r[..n - hh].iter().zip(&r[hh..]).map(|(a, b)| a * b).sum::<f64>() / n as f64;
    }
    gamma
}

/// [`stationary_bridge`] needs at least this many samples of history.
pub const STATIONARY_MIN_HISTORY: usize = 256;

fn distribute_index(cum_at: &[f64], total: f64) -> Vec<i64> {
    let (mut prev, mut counts) = (0i64, Vec::with_capacity(cum_at.len()));
    for (k, &c) in cum_at.iter().enumerate() {
        let v = if k + 1 == cum_at.len() { total } else { c };
        let cum = if v.is_finite() { v.round() as i64 } else { prev };
        counts.push(cum - prev);
        prev = cum;
    }
    counts
}

/// Whole counts for the missing samples: the model's cumulative (pre-side
/// frame) at each one's end, rounded, the last forced to the rounded total.
fn distribute(gap_t_s: &[f64], total: f64, cum_at: impl Fn(f64) -> f64) -> Vec<i64> {
    let (mut prev, mut counts) = (0i64, Vec::with_capacity(gap_t_s.len()));
    for (k, &t) in gap_t_s.iter().enumerate() {
        let v = if k + 1 == gap_t_s.len() { total } else { cum_at(t) };
        let cum = if v.is_finite() { v.round() as i64 } else { prev };
        counts.push(cum - prev);
        prev = cum;
    }
    counts
}

/// The last `k` points of a side (`tail`) or the first `k`.
fn part(s: &Side, k: usize, tail: bool) -> Side {
    let n = s.t_s.len();
    let r = if tail { n.saturating_sub(k)..n } else { 0..k.min(n) };
    Side { t_s: s.t_s[r.clone()].to_vec(), cum: s.cum[r].to_vec() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dithered gyro counter: rate, dither, quantisation; samples `n0..n1`.
    fn counter(rate: f64, amp: f64, f_hz: f64, phase: f64, fs: f64, n: usize) -> Vec<i64> {
        let theta = |k: usize| {
            let t = k as f64 / fs;
            rate * t + amp * (std::f64::consts::TAU * f_hz * t + phase).sin()
        };
        (1..=n).map(|k| theta(k).floor() as i64 - theta(k - 1).floor() as i64).collect()
    }

    fn sides(c: &[i64], gap: std::ops::Range<usize>, k: usize, fs: f64) -> (Side, Side, Vec<f64>, i64) {
        let mid = 0.5 * (gap.start + gap.end) as f64 / fs;
        let t = |i: usize| (i + 1) as f64 / fs - mid;
        let mut pre = Side::default();
        let mut acc = 0i64;
        for i in (gap.start - k..gap.start).rev() {
            pre.t_s.push(t(i));
            pre.cum.push(-acc as f64);
            acc += c[i];
        }
        pre.t_s.reverse();
        pre.cum.reverse();
        let mut post = Side::default();
        let mut acc = 0i64;
        for (i, &ci) in c.iter().enumerate().take(gap.end + k).skip(gap.end) {
            acc += ci;
            post.t_s.push(t(i));
            post.cum.push(acc as f64);
        }
        let truth: i64 = c[gap.clone()].iter().sum();
        (pre, post, gap.map(t).collect(), truth)
    }

    #[test]
    fn a_lost_dither_increment_is_recovered_to_a_fraction_of_a_count() {
        let fs = 2000.0;
        // 150 counts of dither at 420 Hz on a 30 deg/s turn (0.9 arcsec pulses).
        let c = counter(30.0 * 4000.0, 170.0, 420.0, 0.7, fs, 4000);
        let mut worst = 0.0f64;
        let mut z2 = 0.0;
        let mut n = 0;
        for (start, m) in [(1000usize, 1usize), (1500, 2), (2000, 10), (2600, 40), (3000, 100)] {
            let (pre, post, gap_t, truth) = sides(&c, start..start + m, 64.max(m), fs);
            let f = dither_frequency_hz(&c[..start], fs, (300.0, 600.0)).unwrap();
            assert!((f - 420.0).abs() < 0.05, "{f}");
            let b = bridge_channel(&pre, &post, &gap_t, Some(f)).unwrap();
            let got: i64 = b.counts.iter().sum();
            let err = (got - truth) as f64;
            worst = worst.max(err.abs());
            z2 += err * err / b.var_counts2;
            n += 1;
            assert_eq!(b.counts.len(), m);
        }
        // One count is 0.9 arcsec; unbridged, the dither alone is up to 2 x 170.
        assert!(worst <= 2.0, "worst bridge error {worst} counts");
        assert!((z2 / n as f64).sqrt() < 3.0, "error/sigma rms {}", (z2 / n as f64).sqrt());
    }

    /// A gyro on a swaying mount sampled at `fs`: `dither` counts of dither
    /// at 420 Hz, a 35 Hz resonance (damping 0.1) driven by white noise
    /// (`sway_drive` per sample), on a slow turn; 0.9 arcsec pulses
    /// quantised by the counter.
    fn swaying_counter(n: usize, seed: u64, sway_drive: f64, fs: f64, dither: f64) -> Vec<i64> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (wn, z, h) = (std::f64::consts::TAU * 35.0, 0.1, 1.0 / fs);
        let r = (-z * wn * h).exp();
        let (a1, a2) = (2.0 * r * (wn * (1.0 - z * z).sqrt() * h).cos(), -r * r);
        let mut x = [0.0f64; 2];
        let mut prev = 0i64;
        (0..n)
            .map(|k| {
                let g = (-2.0 * (1.0 - uniform()).ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
                let v = a1 * x[1] + a2 * x[0] + sway_drive * g;
                x = [x[1], v];
                let t = (k + 1) as f64 / fs;
                let theta = 4000.0 * t + 3000.0 * t * t + dither * (std::f64::consts::TAU * 420.0 * t + 0.3).sin() + v;
                let c = theta.round() as i64;
                let d = c - prev;
                prev = c;
                d
            })
            .skip(1)
            .collect()
    }

    /// Over 6 seeds x 14 gaps of 1 or 2 samples: (rms error of the
    /// stationary bridge, of the cubic, counts; rms error/sigma of the
    /// stationary bridge). A 2 kHz gyro with 150 counts of dither at
    /// 420 Hz, or (`dithered` false) a 500 Hz one whose dither the unit
    /// strips, as on CAN; 2 s of history, 24 ms (at least 12 samples) after.
    fn bridge_errors(sway_drive: f64, dithered: bool) -> (f64, f64, f64) {
        let (fs, dither, dither_hz) = if dithered { (2000.0, 150.0, Some(420.0)) } else { (500.0, 0.0, None) };
        let side = ((0.024 * fs) as usize).max(12);
        let (history_len, step) = (2 * fs as usize, fs as usize / 4);
        let (mut e2_krig, mut e2_cubic, mut z2, mut n) = (0.0, 0.0, 0.0, 0);
        for seed in 1..=6u64 {
            let c = swaying_counter(6 * fs as usize, seed, sway_drive, fs, dither);
            for (k, start) in (9 * step..23 * step).step_by(step).enumerate() {
                let m = 1 + k % 2;
                let truth: i64 = c[start..start + m].iter().sum();
                let history: Vec<f64> = c[start - history_len..start].iter().map(|&v| v as f64).collect();
                let post: Vec<f64> = c[start + m..start + m + side].iter().map(|&v| v as f64).collect();
                let b = stationary_bridge(&history, side, &post, m, fs, dither_hz).unwrap();
                assert_eq!(b.counts.len(), m);
                let (pre, post_side, gap_t, _) = sides(&c, start..start + m, side, fs);
                let cubic = bridge_channel(&pre, &post_side, &gap_t, dither_hz).unwrap();
                let e = (b.counts.iter().sum::<i64>() - truth) as f64;
                e2_krig += e * e;
                e2_cubic += ((cubic.counts.iter().sum::<i64>() - truth) as f64).powi(2);
                z2 += e * e / b.var_counts2;
                n += 1;
            }
        }
        let nf = n as f64;
        ((e2_krig / nf).sqrt(), (e2_cubic / nf).sqrt(), (z2 / nf).sqrt())
    }

    #[test]
    fn the_stationary_bridge_is_no_worse_than_the_cubic_and_knows_its_error() {
        // Sway of about 2 counts rms at 35 Hz.
        let (krig, cubic, z_rms) = bridge_errors(0.045, true);
        assert!(krig <= cubic, "stationary {krig:.3} vs cubic {cubic:.3} counts rms");
        assert!((1.0 / 1.5..=1.5).contains(&z_rms), "rms(error/sigma) {z_rms:.2}");
    }

    #[test]
    fn at_500_hz_without_dither_the_stationary_bridge_sees_the_sway_the_cubic_misses() {
        // The same sway (about 2 counts rms at 35 Hz) at 500 Hz, where 12
        // samples each side see it coarsely (a CAN unit).
        let (krig, cubic, z_rms) = bridge_errors(0.37, false);
        // Measured: 0.90 against 4.70 counts rms, rms(error/sigma) 1.10.
        assert!(krig < 0.5 * cubic, "stationary {krig:.3} vs cubic {cubic:.3} counts rms");
        assert!((1.0 / 1.5..=1.5).contains(&z_rms), "rms(error/sigma) {z_rms:.2}");
    }

    #[test]
    fn without_sway_the_stationary_bridge_sees_the_quantisation_through() {
        // Dither, turn and quantisation only: the cubic's 12 samples each
        // side leave the quantisation; the stationary bridge's model of it
        // (a first difference of white noise) recovers the lost counts.
        let (krig, cubic, _) = bridge_errors(0.0, true);
        assert!(krig < 0.5 * cubic, "stationary {krig:.3} vs cubic {cubic:.3} counts rms");
    }

    #[test]
    fn a_short_history_is_not_bridged_as_a_stationary_process() {
        let c: Vec<f64> = swaying_counter(400, 1, 0.045, 2000.0, 150.0).iter().map(|&v| v as f64).collect();
        assert!(stationary_bridge(&c[..200], 48, &c[201..249], 1, 2000.0, Some(420.0)).is_none());
    }

    #[test]
    fn the_dither_frequency_is_measured_from_a_long_stretch() {
        let fs = 2000.0;
        let c = counter(30.0 * 4000.0, 170.0, 437.3, 0.7, fs, 1024);
        let f = dither_frequency_hz(&c, fs, (300.0, 600.0)).unwrap();
        assert!((f - 437.3).abs() < 0.01, "{f}");
    }

    #[test]
    fn a_smooth_channel_is_bridged_by_the_polynomial() {
        let fs = 500.0;
        let c = counter(2000.0, 0.0, 400.0, 0.0, fs, 1000);
        let (pre, post, gap_t, truth) = sides(&c, 500..503, 32, fs);
        let b = bridge_channel(&pre, &post, &gap_t, None).unwrap();
        let got: i64 = b.counts.iter().sum();
        assert!((got - truth).abs() <= 1, "{got} vs {truth}");
        assert!(b.var_counts2 < 1.0);
    }

    #[test]
    fn too_few_samples_do_not_bridge() {
        let pre = Side { t_s: vec![-1e-3], cum: vec![0.0] };
        let post = Side { t_s: vec![1e-3], cum: vec![1.0] };
        assert!(bridge_channel(&pre, &post, &[0.0], None).is_none());
    }
}
