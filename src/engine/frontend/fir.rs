//! The dither-stripping FIR: a Kaiser-windowed sinc low-pass, quantised to
//! integer taps that sum to exactly `2^shift`, so that integer pulse counts
//! go through it with no rounding at all and angle is conserved exactly.
//!
//! The filter is combined with the decimator's sum over `D` samples into one
//! filter `c = h * ones(D)`, evaluated only every `D` input samples
//! (polyphase in effect). Each of the `D` phases of `c` sums to `sum(h)`, so
//! every input sample contributes exactly `2^shift` to the outputs in total.

use super::increment::FrontEndError;

/// The designed filter.
#[derive(Debug, Clone)]
pub struct Fir {
    /// `h`, integer, symmetric, `sum == 1 << shift`.
    pub taps: Vec<i64>,
    /// `h * ones(D)`: what one decimated output increment is (symmetric).
    pub combined: Vec<i64>,
    pub shift: u32,
    /// Group delay of `h` in input samples: `(len - 1) / 2`.
    pub delay: usize,
    pub decimation: usize,
    /// Worst rejection over [stopband, Nyquist] of the integer taps, dB.
    pub rejection_db: f64,
}

/// Modified Bessel function of the first kind, order 0 (power series).
fn bessel_i0(x: f64) -> f64 {
    let mut sum = 1.0;
    let mut term = 1.0;
    let q = x * x / 4.0;
    for k in 1..200 {
        term *= q / (k as f64 * k as f64);
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
    }
    sum
}

/// Kaiser-windowed sinc with `n` (odd) taps and cutoff `fc / fs`, normalised to sum 1.
fn kaiser_sinc(n: usize, fc_over_fs: f64, beta: f64) -> Vec<f64> {
    let m = (n - 1) as f64 / 2.0;
    let i0b = bessel_i0(beta);
    let mut h: Vec<f64> = (0..n)
        .map(|i| {
            let t = i as f64 - m;
            let x = 2.0 * fc_over_fs * t;
            let sinc = if t == 0.0 { 1.0 } else { (std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x) };
            let r = if m > 0.0 { t / m } else { 0.0 };
            let w = bessel_i0(beta * (1.0 - r * r).max(0.0).sqrt()) / i0b;
            2.0 * fc_over_fs * sinc * w
        })
        .collect();
    let s: f64 = h.iter().sum();
    for v in &mut h {
        *v /= s;
    }
    h
}

/// Magnitude of the response of integer taps scaled by `2^-shift` at `f / fs`.
pub fn response(taps: &[i64], shift: u32, f_over_fs: f64) -> f64 {
    let scale = (shift as f64).exp2();
    let (mut re, mut im) = (0.0, 0.0);
    for (i, &t) in taps.iter().enumerate() {
        let ph = -2.0 * std::f64::consts::PI * f_over_fs * i as f64;
        re += t as f64 * ph.cos();
        im += t as f64 * ph.sin();
    }
    (re * re + im * im).sqrt() / scale
}

/// Worst (smallest) rejection in dB over `[lo, hi]` Hz, on a dense grid.
pub fn min_rejection_db(taps: &[i64], shift: u32, fs: f64, lo: f64, hi: f64) -> f64 {
    let n = 2000;
    (0..=n)
        .map(|i| {
            let f = lo + (hi - lo) * i as f64 / n as f64;
            -20.0 * response(taps, shift, f / fs).max(1e-300).log10()
        })
        .fold(f64::INFINITY, f64::min)
}

impl Fir {
    /// Design for input rate `fs`, decimation `d`, flat to `pass` Hz, `reject_db` from `stop` Hz.
    pub fn design(fs: f64, d: usize, pass: f64, stop: f64, reject_db: f64) -> Result<Self, FrontEndError> {
        let nyq = fs / 2.0;
        if !(pass > 0.0 && stop > pass && stop < nyq) {
            return Err(FrontEndError::Fir(format!(
                "filter.fir_passband_hz = {pass} and fir_stopband_hz = {stop} must satisfy 0 < pass < stop < Nyquist ({nyq} Hz at imu.sample_rate_hz = {fs})"
            )));
        }
        // Largest shift such that |sum c_int * count| cannot overflow i64 for
        // any i32 count: 2^31 * sum|c| <= 2^31 * D * 1.25 * 2^shift < 2^62.
        let dbits = (d as f64 * 1.25).log2().ceil() as u32;
        let shift = 30u32.saturating_sub(dbits).clamp(12, 30);
        let scale = (shift as f64).exp2();
        let beta = if reject_db > 50.0 {
            0.1102 * (reject_db - 8.7)
        } else {
            0.5842 * (reject_db - 21.0).max(0.0).powf(0.4) + 0.07886 * (reject_db - 21.0).max(0.0)
        };
        let dw = 2.0 * std::f64::consts::PI * (stop - pass) / fs;
        let mut n = ((reject_db - 7.95) / (2.285 * dw)).ceil() as usize + 1;
        n |= 1;
        let fc = (pass + stop) / 2.0 / fs;
        // The Kaiser estimate can fall a little short: grow until the integer taps verify.
        for _ in 0..64 {
            let h = kaiser_sinc(n, fc, beta);
            let m = (n - 1) / 2;
            let mut taps: Vec<i64> = h.iter().map(|v| (v * scale).round() as i64).collect();
            for i in 0..m {
                taps[n - 1 - i] = taps[i];
            }
            // The centre tap takes the rounding: the sum is exactly 2^shift and symmetry holds.
            let side: i64 = taps[..m].iter().sum();
            taps[m] = (1i64 << shift) - 2 * side;
            let rejection_db = min_rejection_db(&taps, shift, fs, stop, nyq);
            if rejection_db >= reject_db {
                let mut combined = vec![0i64; n + d - 1];
                for (i, &t) in taps.iter().enumerate() {
                    for c in &mut combined[i..i + d] {
                        *c += t;
                    }
                }
                return Ok(Self { taps, combined, shift, delay: m, decimation: d, rejection_db });
            }
            n += 2;
        }
        Err(FrontEndError::Fir(format!(
            "cannot reach filter.fir_rejection_db = {reject_db} dB with fir_passband_hz = {pass}, fir_stopband_hz = {stop}: widen the transition band or lower the rejection"
        )))
    }
}
