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
//! velocity, exact up to its quantisation):
//!
//! `S(t) = a_side + b1 t + b2 t^2 + b3 t^3 [+ A cos 2 pi f t + B sin 2 pi f t]`
//!
//! with one offset per side (`a_pre`: the cumulative is zero at the end of
//! the last sample before the gap; `a_post`: zero at the end of the last
//! missing sample), a cubic for the slow motion, and for a dithered gyro a
//! sinusoid whose frequency `f` is searched in the dither band (the exact
//! frequency is never configured). The missing total is `a_pre - a_post`;
//! its variance is the least-squares variance of that difference with the
//! fit's own residual scatter, plus the rounding to whole counts: the data,
//! not a setting, say how well the gap is known.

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
    /// The dither frequency the fit found, Hz (dithered channels).
    pub dither_hz: Option<f64>,
}

/// How the sinusoid's frequency is found.
#[derive(Debug, Clone, Copy)]
pub struct DitherSearch {
    pub band_hz: (f64, f64),
    /// The frequency found at the previous gap on this channel: searched
    /// first, near it.
    pub hint_hz: Option<f64>,
    /// A frequency measured on a long stretch of data ([`dither_frequency_hz`]):
    /// used as it is (a short window around a gap knows it far less well).
    pub known_hz: Option<f64>,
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

fn fit(pre: &Side, post: &Side, scale: f64, f_hz: Option<f64>) -> Option<Fit> {
    fit_degree(pre, post, scale, POLY, f_hz)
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

/// Golden-section search of the residual over `[lo, hi]`.
fn refine(pre: &Side, post: &Side, scale: f64, mut lo: f64, mut hi: f64) -> Option<(f64, Fit)> {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let rss = |f: f64| fit(pre, post, scale, Some(f)).map_or(f64::INFINITY, |r| r.rss);
    let (mut a, mut b) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut fa, mut fb) = (rss(a), rss(b));
    for _ in 0..24 {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - g * (hi - lo);
            fa = rss(a);
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + g * (hi - lo);
            fb = rss(b);
        }
    }
    let f = 0.5 * (lo + hi);
    fit(pre, post, scale, Some(f)).map(|r| (f, r))
}

/// Fit one channel and reconstruct its `gap_t_s.len()` missing samples,
/// whose end times (relative to the gap midpoint) are `gap_t_s`.
pub fn bridge_channel(pre: &Side, post: &Side, gap_t_s: &[f64], dither: Option<DitherSearch>) -> Option<ChannelBridge> {
    if dither.is_none() {
        // No dither: the short window (motion and sway are locally cubic).
        let k = SHORT_SIDE.max(gap_t_s.len());
        if pre.t_s.len() > k || post.t_s.len() > k {
            return bridge_channel(&part(pre, k, true), &part(post, k, false), gap_t_s, None);
        }
    }
    let first = *pre.t_s.first()?;
    let last = *post.t_s.last()?;
    let scale = 0.5 * (last - first).abs().max(1e-6);
    let (f_hz, best) = match dither {
        None => (None, fit(pre, post, scale, None)?),
        Some(DitherSearch { known_hz: Some(f), .. }) => (Some(f), fit(pre, post, scale, Some(f))?),
        Some(d) => {
            let span = last - first;
            // The residual's dip is about 1 / span wide: step well inside it.
            let step = (0.25 / span).max(0.05);
            let (lo, hi) = d.band_hz;
            let local = d.hint_hz.and_then(|h| refine(pre, post, scale, (h - step).max(lo), (h + step).min(hi)));
            let poly_rss = fit(pre, post, scale, None).map_or(f64::INFINITY, |r| r.rss);
            let good = |r: &Fit| r.rss < 0.05 * poly_rss || poly_rss.is_infinite();
            match local {
                Some((f, r)) if good(&r) => (Some(f), r),
                _ => {
                    let mut best: Option<(f64, f64)> = None;
                    let mut f = lo;
                    while f <= hi {
                        if let Some(r) = fit(pre, post, scale, Some(f)) {
                            if best.is_none_or(|b| r.rss < b.1) {
                                best = Some((f, r.rss));
                            }
                        }
                        f += step;
                    }
                    let (f0, _) = best?;
                    let (f, r) = refine(pre, post, scale, (f0 - step).max(lo), (f0 + step).min(hi))?;
                    (Some(f), r)
                }
            }
        }
    };
    if let Some(f) = f_hz {
        if let Some(b) = two_stage(pre, post, gap_t_s, f) {
            return Some(b);
        }
    }
    let dof = (best.n - best.p).max(1) as f64;
    // The scatter is at least the counter's own quantisation (1/12 count^2).
    let s2 = (best.rss / dof).max(1.0 / 12.0);
    let var_total = s2 * (best.cov_unscaled[(0, 0)] + best.cov_unscaled[(1, 1)] - 2.0 * best.cov_unscaled[(0, 1)]);
    let total = best.beta[0] - best.beta[1];
    // What the data cannot tell: how much the total depends on the model's
    // order (motion the cubic does not follow, absorber sway), counted in full.
    // Both ways: a higher order (what the cubic misses) and a lower one (what
    // the cubic may invent from noise); the larger disagreement counts.
    let alt_sq = |degree: usize| {
        fit_degree(pre, post, scale, degree, f_hz).map_or(0.0, |alt| (alt.beta[0] - alt.beta[1] - total).powi(2))
    };
    let var_total = var_total + alt_sq(POLY + 2).max(alt_sq(POLY - 1));
    if !(total.is_finite() && var_total.is_finite()) || total.abs() > 1e15 {
        return None;
    }
    // The cumulative at the end of each missing sample, from the pre side's
    // model, rounded; the last is the total.
    let p = best.p;
    let counts = distribute(gap_t_s, total, |t| {
        let mut row = vec![0.0; p];
        basis(t, scale, POLY, f_hz, &mut row[2..]);
        best.beta[0] + (2..p).map(|i| row[i] * best.beta[i]).sum::<f64>()
    });
    Some(ChannelBridge { counts, var_counts2: var_total, dither_hz: f_hz })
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

/// A dithered channel: the sinusoid from the long window (where it is
/// well separated from a degree-7 polynomial), then the rest (motion,
/// sway) bridged by a cubic on the short window with the sinusoid removed.
fn two_stage(pre: &Side, post: &Side, gap_t_s: &[f64], f: f64) -> Option<ChannelBridge> {
    let (first, last) = (*pre.t_s.first()?, *post.t_s.last()?);
    let scale = 0.5 * (last - first).abs().max(1e-6);
    let long = fit_degree(pre, post, scale, DITHER_FIT_DEGREE, Some(f))?;
    let (ia, ib) = (2 + DITHER_FIT_DEGREE, 3 + DITHER_FIT_DEGREE);
    let (a, b) = (long.beta[ia], long.beta[ib]);
    let w = std::f64::consts::TAU * f;
    let sine = |t: f64| a * (w * t).cos() + b * (w * t).sin();
    let strip =
        |s: &Side| Side { t_s: s.t_s.clone(), cum: s.t_s.iter().zip(&s.cum).map(|(t, y)| y - sine(*t)).collect() };
    let k = SHORT_SIDE.max(gap_t_s.len());
    let (pre_s, post_s) = (strip(&part(pre, k, true)), strip(&part(post, k, false)));
    let t_edge0 = *pre_s.t_s.last()?;
    let t_edge1 = *gap_t_s.last()?;
    let short_scale = 0.5 * (post_s.t_s.last()? - pre_s.t_s.first()?).abs().max(1e-6);
    let fit3 = fit_degree(&pre_s, &post_s, short_scale, POLY, None)?;
    let dof = (fit3.n - fit3.p).max(1) as f64;
    let s2 = (fit3.rss / dof).max(1.0 / 12.0);
    let c = &fit3.cov_unscaled;
    let mut var = s2 * (c[(0, 0)] + c[(1, 1)] - 2.0 * c[(0, 1)]);
    let total = fit3.beta[0] - fit3.beta[1];
    // Model order on the short window, counted in full.
    if let Some(alt) = fit_degree(&pre_s, &post_s, short_scale, POLY + 2, None) {
        var += (alt.beta[0] - alt.beta[1] - total).powi(2);
    }
    // The sinusoid's own uncertainty across the gap edges.
    let s2l = (long.rss / (long.n - long.p).max(1) as f64).max(1.0 / 12.0);
    let g = [(w * t_edge1).cos() - (w * t_edge0).cos(), (w * t_edge1).sin() - (w * t_edge0).sin()];
    let cl = &long.cov_unscaled;
    var += s2l * (g[0] * g[0] * cl[(ia, ia)] + 2.0 * g[0] * g[1] * cl[(ia, ib)] + g[1] * g[1] * cl[(ib, ib)]);
    if !(total.is_finite() && var.is_finite()) || total.abs() > 1e15 {
        return None;
    }
    let counts = distribute(gap_t_s, total, |t| {
        let mut row = vec![0.0; fit3.p];
        basis(t, short_scale, POLY, None, &mut row[2..]);
        fit3.beta[0] + (2..fit3.p).map(|i| row[i] * fit3.beta[i]).sum::<f64>() + sine(t)
    });
    Some(ChannelBridge { counts, var_counts2: var, dither_hz: Some(f) })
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
            let d = DitherSearch { band_hz: (300.0, 600.0), hint_hz: None, known_hz: None };
            let b = bridge_channel(&pre, &post, &gap_t, Some(d)).unwrap();
            let got: i64 = b.counts.iter().sum();
            let err = (got - truth) as f64;
            worst = worst.max(err.abs());
            z2 += err * err / b.var_counts2;
            n += 1;
            assert!((b.dither_hz.unwrap() - 420.0).abs() < 0.5, "{:?}", b.dither_hz);
            assert_eq!(b.counts.len(), m);
        }
        // One count is 0.9 arcsec; unbridged, the dither alone is up to 2 x 170.
        assert!(worst <= 2.0, "worst bridge error {worst} counts");
        assert!((z2 / n as f64).sqrt() < 3.0, "error/sigma rms {}", (z2 / n as f64).sqrt());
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
