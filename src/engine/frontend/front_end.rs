//! The [`FrontEnd`] itself: the delay line, the combined filter, the
//! lost-sample bridge's bookkeeping and the stillness verdict, one sample at
//! a time.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};
use station_drivers::imu::{status, Sample};

use super::bridge;
use super::fir::Fir;
use super::increment::{FrontEndCounters, FrontEndError, NavIncrement};
use super::still::StillnessDetector;
use crate::engine::config::EngineConfig;
use crate::result::AccelStage1Result;

// The tests beside this file read its private constants.
#[cfg(test)]
#[path = "tests.rs"]
mod tests;

const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;

/// A gap held open until enough samples after it have arrived.
#[derive(Debug, Clone)]
struct OpenGap {
    missing: usize,
    /// End time of the last sample before the gap (unwrapped, us).
    t_before_us: i64,
    /// The samples received after it: counts, end time, gyro valid.
    post: Vec<([i64; 6], i64, bool)>,
}

/// Samples kept before a gap for the bridge fit.
const BRIDGE_WINDOW_S: f64 = 0.024;
const BRIDGE_MIN_SIDE: usize = 12;
const BRIDGE_MAX_SIDE: usize = 1024;
/// A dithered gyro's gap is bridged as a stationary process whose
/// autocovariance is measured on this much history before the gap
/// ([`bridge::stationary_bridge`]; at least [`BRIDGE_MAX_SIDE`] samples).
const STATIONARY_HISTORY_S: f64 = 2.0;
const STATIONARY_MAX_HISTORY: usize = 8192;
/// The longest window (samples before, gap, samples after) a dithered
/// gyro's gap is bridged over (by the stationary bridge). Its drift is a
/// quadratic rate: over 0.15 s (a 100-sample gap at 2000 Hz) its sigma
/// holds through the table's turns (rms error/sigma 1.01-1.07); over 0.3 s
/// (200 samples) it is too small (1.8), and so is the dither's cubic
/// bridge's (1.15-1.54 at 150-200 samples): a longer gap restarts the
/// navigation.
const KRIGING_MAX_WINDOW_S: f64 = 0.2;
/// The dither frequency is measured on at least this many samples before a
/// gap, and again after this long (it drifts with temperature).
const DITHER_MIN_SAMPLES: usize = 512;
const DITHER_REMEASURE_US: i64 = 30_000_000;

#[derive(Debug, Clone, Copy)]
struct Prev {
    seq: u16,
    t_us: u32,
    t_unw_us: i64,
    gyro_valid: bool,
}

/// One gap bridged, per channel (gyro x y z, accel x y z).
struct GapBridge {
    /// Whole counts of each missing sample.
    counts: Vec<[i64; 6]>,
    /// Variance of the missing total, rad^2 or (m/s)^2.
    var: [f64; 6],
    /// The prediction's fraction of a count beyond the whole counts.
    fraction: [f64; 6],
}

#[derive(Clone)]
pub struct FrontEnd {
    nominal_us: f64,
    d: usize,
    /// Combined filter (symmetric, so no reversal needed), length `len`.
    taps: Vec<i64>,
    len: usize,
    delay: usize,
    inv_scale: f64,
    fir: Option<Fir>,
    /// Per channel (gyro x y z, accel x y z): the last `len` counts, written
    /// twice so that the window is always one contiguous slice.
    hist: Vec<[i64; 6]>,
    t_hist: Vec<i64>,
    w: usize,
    phase: usize,
    n_seg: u64,
    t_seg_first_us: i64,
    block_gyro_valid: bool,
    prev: Option<Prev>,
    gyro_w_rad: [f64; 3],
    accel_w_m_s: [f64; 3],
    accel_comp: Option<(Matrix3<f64>, Vector3<f64>)>,
    /// The most recent samples of the segment (bridge fits' "before" side).
    recent: VecDeque<([i64; 6], i64)>,
    /// How many samples `recent` keeps.
    recent_cap: usize,
    /// How many of the newest `recent` samples were received (not bridged):
    /// a fit never leans on an earlier bridge's output, whose error it
    /// would inherit unseen.
    received_run: usize,
    open_gap: Option<OpenGap>,
    side_len: usize,
    dither_band_hz: Option<(f64, f64)>,
    /// Each gyro's dither frequency measured on a long stretch, and when (us).
    dither_measured: [Option<(f64, i64)>; 3],
    fs_hz: f64,
    require_gyros: bool,
    /// Per-sample count limits (plausibility).
    max_counts: [i64; 6],
    pending_var: [f64; 6],
    /// The bridges' fractions of a count (counts), for the next increment.
    pending_fraction: [f64; 6],
    pending_lost: u32,
    pending_gap: bool,
    last_t_s: Option<f64>,
    max_bridge: u64,
    still: StillnessDetector,
    counters: FrontEndCounters,
}

impl FrontEnd {
    pub fn new(cfg: &EngineConfig, accel_comp: Option<&AccelStage1Result>) -> Result<Self, FrontEndError> {
        let fs = cfg.imu.sample_rate_hz;
        let nav = cfg.filter.nav_rate_hz;
        let ratio = fs / nav;
        let d = ratio.round();
        if !(d >= 1.0 && (ratio - d).abs() < 1e-9 * ratio.max(1.0)) {
            let suggest_hz = fs / d.max(1.0);
            return Err(FrontEndError::Decimation { nav_hz: nav, fs_hz: fs, suggest_hz });
        }
        let d = d as usize;
        let recent_cap = ((STATIONARY_HISTORY_S * fs).ceil() as usize).clamp(BRIDGE_MAX_SIDE, STATIONARY_MAX_HISTORY);
        let (fir, taps, shift, delay) = if cfg.strip_dither {
            let f = &cfg.filter;
            let fir = Fir::design(fs, d, f.fir_passband_hz, f.fir_stopband_hz, f.fir_rejection_db)?;
            let (taps, shift, delay) = (fir.combined.clone(), fir.shift, fir.delay);
            (Some(fir), taps, shift, delay)
        } else {
            (None, vec![1i64; d], 0, 0)
        };
        let len = taps.len();
        let accel_comp = match accel_comp {
            None => None,
            Some(r) => {
                let dk = Matrix3::from_diagonal(&Vector3::from(r.scale_factor_ppm).scale(1e-6));
                let a = Matrix3::identity() + dk + r.misalignment_arcsec.to_matrix().scale(ARCSEC_RAD);
                let inv = a.try_inverse().filter(|m| m.iter().all(|v| v.is_finite()));
                let bias = Vector3::from(r.bias_m_s2);
                match inv {
                    Some(inv) if bias.iter().all(|v| v.is_finite()) => Some((inv, bias)),
                    _ => return Err(FrontEndError::AccelComp),
                }
            }
        };
        let f = &cfg.filter;
        let sub_len = ((f.still_subwindow_s * nav).round() as usize).max(1);
        let margin = (f.still_margin_s / (sub_len as f64 / nav)).ceil() as usize;
        Ok(Self {
            nominal_us: 1e6 / fs,
            d,
            taps,
            len,
            delay,
            inv_scale: (-(shift as f64)).exp2(),
            fir,
            hist: vec![[0i64; 6]; 2 * len],
            t_hist: vec![0i64; 2 * len],
            w: 0,
            phase: 0,
            n_seg: 0,
            t_seg_first_us: 0,
            block_gyro_valid: true,
            prev: None,
            gyro_w_rad: cfg.imu.gyro_pulse_arcsec.map(|w| w * ARCSEC_RAD),
            accel_w_m_s: cfg.imu.accel_pulse_m_s,
            accel_comp,
            recent: VecDeque::with_capacity(recent_cap),
            recent_cap,
            received_run: 0,
            open_gap: None,
            side_len: ((BRIDGE_WINDOW_S * fs).ceil() as usize).clamp(BRIDGE_MIN_SIDE, BRIDGE_MAX_SIDE),
            dither_band_hz: cfg.strip_dither.then_some((f.dither_band_hz[0], f.dither_band_hz[1])),
            dither_measured: [None; 3],
            fs_hz: fs,
            require_gyros: true,
            max_counts: {
                let g = cfg.imu.gyro_range_deg_s * 3600.0 / fs;
                let a = cfg.imu.accel_range_m_s2 / fs;
                let p = &cfg.imu;
                let lim = |x: f64| if x.is_finite() { x.ceil().clamp(1.0, 4.0e18) as i64 } else { i64::MAX };
                [
                    lim(g / p.gyro_pulse_arcsec[0]),
                    lim(g / p.gyro_pulse_arcsec[1]),
                    lim(g / p.gyro_pulse_arcsec[2]),
                    lim(a / p.accel_pulse_m_s[0]),
                    lim(a / p.accel_pulse_m_s[1]),
                    lim(a / p.accel_pulse_m_s[2]),
                ]
            },
            pending_var: [0.0; 6],
            pending_fraction: [0.0; 6],
            pending_lost: 0,
            pending_gap: false,
            last_t_s: None,
            max_bridge: f.max_bridge_samples as u64,
            still: StillnessDetector::new(sub_len, margin, f.still_rate_deg_s.to_radians(), f.still_accel_change_m_s2),
            counters: FrontEndCounters::default(),
        })
    }

    /// Stage 1 runs with the gyros off: their invalid bits are expected and
    /// the sample is used for its accelerometers.
    pub fn gyros_required(mut self, required: bool) -> Self {
        self.require_gyros = required;
        self
    }

    /// The dither FIR, when stripping is on.
    pub fn fir(&self) -> Option<&Fir> {
        self.fir.as_ref()
    }

    /// FIR group delay, seconds (removed from `t_s`).
    pub fn delay_s(&self) -> f64 {
        self.delay as f64 * self.nominal_us * 1e-6
    }

    pub fn decimation(&self) -> usize {
        self.d
    }

    /// The latest stillness verdict released.
    pub fn is_still(&self) -> bool {
        self.still.last_verdict()
    }

    pub fn counters(&self) -> FrontEndCounters {
        self.counters
    }

    pub fn push(&mut self, s: &Sample, out: &mut Vec<NavIncrement>) {
        let gyro_valid = s.status & status::GYROS_VALID == status::GYROS_VALID;
        let c = [
            s.gyro_counts[0] as i64,
            s.gyro_counts[1] as i64,
            s.gyro_counts[2] as i64,
            s.accel_counts[0] as i64,
            s.accel_counts[1] as i64,
            s.accel_counts[2] as i64,
        ];
        // A sample that cannot be used is a lost one: skipped here, so the
        // next good sample sees the seq gap and bridges it.
        if s.status & status::ACCELS_VALID != status::ACCELS_VALID || (self.require_gyros && !gyro_valid) {
            self.counters.invalid_samples += 1;
            return;
        }
        if c.iter().zip(&self.max_counts).any(|(v, m)| v.abs() > *m) {
            self.counters.implausible_samples += 1;
            return;
        }
        let t_unw = match self.prev {
            None => s.t_us as i64,
            Some(p) => {
                let dseq = s.seq.wrapping_sub(p.seq) as i64;
                // Signed: a clock that steps back is a fault, not a 71-minute wrap.
                let dt_us = s.t_us.wrapping_sub(p.t_us) as i32 as i64;
                if dseq == 0 || (dseq > 32768 && dt_us <= 0) {
                    // The same frame again, or an older one: nothing new in it.
                    self.counters.duplicates += 1;
                    return;
                }
                let steps = if dseq == 1 && (dt_us as f64 - self.nominal_us).abs() < 0.5 * self.nominal_us {
                    1
                } else {
                    (dt_us as f64 / self.nominal_us).round() as i64
                };
                // seq wraps every 65536 samples; the clock tells a wrap-sized loss.
                let long_by_time = steps > dseq + 32768;
                let consistent = dt_us > 0 && ((steps - dseq).abs() <= 2 || long_by_time);
                if !consistent {
                    self.counters.clock_jumps += 1;
                }
                let t_unw =
                    if consistent { p.t_unw_us + dt_us } else { p.t_unw_us + (dseq as f64 * self.nominal_us) as i64 };
                let lost = if long_by_time { steps - 1 } else { dseq - 1 };
                if lost > 0 {
                    self.counters.lost_samples += lost as u64;
                    let lost_u32 = u32::try_from(lost).unwrap_or(u32::MAX);
                    // dseq > 32768 with the clock going forward: the unit restarted.
                    let bridgeable = !long_by_time && dseq <= 32768;
                    if !(bridgeable && self.open(lost as usize, p, out)) {
                        self.close_gap(out);
                        self.counters.gaps += 1;
                        self.end_segment(out);
                        self.pending_lost = self.pending_lost.saturating_add(lost_u32);
                        self.pending_gap = true;
                    }
                }
                t_unw
            }
        };
        self.prev = Some(Prev { seq: s.seq, t_us: s.t_us, t_unw_us: t_unw, gyro_valid });
        self.counters.samples += 1;
        match self.open_gap.as_mut() {
            Some(g) => {
                g.post.push((c, t_unw, gyro_valid));
                if g.post.len() >= self.side_len.max(g.missing) {
                    self.close_gap(out);
                }
            }
            None => self.ingest(c, t_unw, gyro_valid, out),
        }
    }

    /// End of data: emit everything still in the delay line (zero-padded, so
    /// every received count is accounted for) and release all verdicts.
    pub fn flush(&mut self, out: &mut Vec<NavIncrement>) {
        self.close_gap(out);
        self.end_segment(out);
        self.prev = None;
    }

    /// A gap of `missing` samples after `p`: open it (or grow the open one).
    /// False when it cannot be bridged: the caller restarts the segment.
    fn open(&mut self, missing: usize, p: Prev, out: &mut Vec<NavIncrement>) -> bool {
        let max = self.max_bridge as usize;
        if let Some(g) = self.open_gap.as_mut() {
            if g.post.len() >= BRIDGE_MIN_SIDE.min(self.side_len) {
                // Enough after the first gap to close it; this one opens anew.
                self.close_gap(out);
            } else {
                // Too close to the previous gap: one gap, the few samples
                // between them given up with it.
                let merged = g.missing + g.post.len() + missing;
                if merged > max {
                    return false;
                }
                self.counters.lost_samples += g.post.len() as u64;
                g.missing = merged;
                g.post.clear();
                return true;
            }
        }
        if missing > max || self.received_run.min(self.recent.len()) < BRIDGE_MIN_SIDE.min(self.side_len) {
            return false;
        }
        self.open_gap = Some(OpenGap { missing, t_before_us: p.t_unw_us, post: Vec::new() });
        true
    }

    /// Bridge the open gap (if any) from the samples around it and feed the
    /// bridged and the held samples on; a gap the data cannot bridge
    /// restarts the segment instead.
    fn close_gap(&mut self, out: &mut Vec<NavIncrement>) {
        let Some(g) = self.open_gap.take() else { return };
        let gyro_valid = g.post.first().is_none_or(|p| p.2);
        match self.bridge(&g) {
            Some(GapBridge { counts, var, fraction }) => {
                self.counters.bridged_samples += g.missing as u64;
                for (acc, f) in self.pending_fraction.iter_mut().zip(fraction) {
                    *acc += f;
                }
                self.pending_lost = self.pending_lost.saturating_add(u32::try_from(g.missing).unwrap_or(u32::MAX));
                for (acc, v) in self.pending_var.iter_mut().zip(var) {
                    *acc += v;
                }
                let t_after = g.post.first().map_or(g.t_before_us, |p| p.1);
                for (i, c) in counts.into_iter().enumerate() {
                    let t = g.t_before_us + (t_after - g.t_before_us) * (i as i64 + 1) / (g.missing as i64 + 1);
                    self.ingest(c, t, gyro_valid, out);
                }
                self.received_run = 0;
            }
            None => {
                self.counters.gaps += 1;
                self.end_segment(out);
                self.pending_lost = self.pending_lost.saturating_add(u32::try_from(g.missing).unwrap_or(u32::MAX));
                self.pending_gap = true;
            }
        }
        for (c, t, v) in g.post {
            self.ingest(c, t, v, out);
        }
    }

    /// The missing samples' whole counts and, per channel, the variance of
    /// their total in physical units (rad^2, (m/s)^2) and the prediction's
    /// fraction of a count beyond the whole counts.
    fn bridge(&mut self, g: &OpenGap) -> Option<GapBridge> {
        use bridge::{bridge_channel, dither_frequency_hz, Side};
        let first_post = g.post.first()?;
        let (t_before, t_after) = (g.t_before_us, first_post.1);
        let m = g.missing as i64;
        let mid_us = 0.5 * (t_before + t_after - (t_after - t_before) / (m + 1)) as f64;
        let rel = |t_us: i64| (t_us as f64 - mid_us) * 1e-6;
        let k_pre = self.recent.len().min(self.received_run).min(self.side_len.max(g.missing));
        let pre_samples: Vec<&([i64; 6], i64)> = self.recent.iter().skip(self.recent.len() - k_pre).collect();
        let gap_t: Vec<f64> = (0..m).map(|i| rel(t_before + (t_after - t_before) * (i + 1) / (m + 1))).collect();
        let mut counts = vec![[0i64; 6]; g.missing];
        let mut var = [0.0; 6];
        let mut fraction = [0.0; 6];
        for ch in 0..6 {
            let mut pre = Side::default();
            let mut acc = 0i64;
            for (c, t) in pre_samples.iter().rev() {
                pre.t_s.push(rel(*t));
                pre.cum.push(-acc as f64);
                acc = acc.saturating_add(c[ch]);
            }
            pre.t_s.reverse();
            pre.cum.reverse();
            let mut post = Side::default();
            let mut acc = 0i64;
            for (c, t, _) in &g.post {
                acc = acc.saturating_add(c[ch]);
                post.t_s.push(rel(*t));
                post.cum.push(acc as f64);
            }
            let dither_hz = match (ch < 3, self.dither_band_hz) {
                (true, Some(band_hz)) => {
                    let skip = self.recent.len().saturating_sub(BRIDGE_MAX_SIDE);
                    let counts = || self.recent.iter().skip(skip).map(|(c, _)| c[ch]).collect::<Vec<i64>>();
                    let stale =
                        self.dither_measured[ch].is_none_or(|(_, t)| (t_before - t).abs() > DITHER_REMEASURE_US);
                    if stale && self.recent.len() >= DITHER_MIN_SAMPLES {
                        self.dither_measured[ch] =
                            dither_frequency_hz(&counts(), self.fs_hz, band_hz).map(|f| (f, t_before));
                    }
                    // Early in the first segment: what there is, not kept.
                    // No frequency at all: the gap cannot be bridged.
                    Some(match self.dither_measured[ch] {
                        Some((f, _)) => f,
                        None => dither_frequency_hz(&counts(), self.fs_hz, band_hz)?,
                    })
                }
                _ => None,
            };
            // Kriging only over a window its quadratic rate can follow
            // through a turn's start or stop (examples/bridge_study.rs).
            let window_s = (k_pre + g.missing + g.post.len()) as f64 / self.fs_hz;
            // Longer, the dither's cubic bridge reports a sigma too small
            // (rms error/sigma 1.15-1.54 at 150-200 samples at 2 kHz, up to
            // 22 of 300 errors beyond 3 sigma): not bridged, the navigation
            // restarts.
            if dither_hz.is_some() && window_s > KRIGING_MAX_WINDOW_S {
                return None;
            }
            // A gyro whose dither the unit strips (CAN) is a stationary
            // process too, without the sinusoid.
            let undithered_gyro = ch < 3 && self.dither_band_hz.is_none();
            let stationary = (window_s <= KRIGING_MAX_WINDOW_S && (dither_hz.is_some() || undithered_gyro))
                .then(|| {
                    let history: Vec<f64> = self.recent.iter().map(|(c, _)| c[ch] as f64).collect();
                    let after: Vec<f64> = g.post.iter().map(|(c, _, _)| c[ch] as f64).collect();
                    bridge::stationary_bridge(&history, k_pre, &after, g.missing, self.fs_hz, dither_hz)
                })
                .flatten();
            let b = match stationary {
                Some(b) => b,
                None => bridge_channel(&pre, &post, &gap_t, dither_hz)?,
            };
            let mut clamped = false;
            for (k, c) in b.counts.iter().enumerate() {
                counts[k][ch] = (*c).clamp(-self.max_counts[ch], self.max_counts[ch]);
                clamped |= counts[k][ch] != *c;
            }
            // A whole count rounded away is still angle (or velocity) the
            // prediction holds: rounding a third-of-a-count prediction to
            // whole counts errs by a count one time in eight
            // (examples/gap_errors.rs), a long tail its variance does not show.
            if !clamped && b.fraction.is_finite() {
                fraction[ch] = b.fraction;
            }
            let w = if ch < 3 { self.gyro_w_rad[ch] } else { self.accel_w_m_s[ch - 3] };
            var[ch] = b.var_counts2 * w * w;
        }
        Some(GapBridge { counts, var, fraction })
    }

    #[inline]
    fn ingest(&mut self, c: [i64; 6], t_unw_us: i64, gyro_valid: bool, out: &mut Vec<NavIncrement>) {
        if self.n_seg == 0 {
            self.t_seg_first_us = t_unw_us;
        }
        let (w, len) = (self.w, self.len);
        self.hist[w] = c;
        self.hist[w + len] = c;
        self.t_hist[w] = t_unw_us;
        self.t_hist[w + len] = t_unw_us;
        if self.recent.len() == self.recent_cap {
            self.recent.pop_front();
        }
        self.recent.push_back((c, t_unw_us));
        self.received_run += 1;
        self.w = if w + 1 == len { 0 } else { w + 1 };
        self.n_seg += 1;
        self.block_gyro_valid &= gyro_valid;
        self.phase += 1;
        if self.phase == self.d {
            self.phase = 0;
            self.emit(out);
        }
    }

    fn emit(&mut self, out: &mut Vec<NavIncrement>) {
        let (w, len) = (self.w, self.len);
        // The combined filter is symmetric: fold the window, half the multiplies.
        // Wrapping arithmetic: the tap scale is chosen so that no i32 input
        // can overflow; wrapping only keeps hostile input from panicking.
        let win = &self.hist[w..w + len];
        let half = len / 2;
        let mut acc = [0i64; 6];
        for i in 0..half {
            let (t, a, b) = (self.taps[i], &win[i], &win[len - 1 - i]);
            for ch in 0..6 {
                acc[ch] = acc[ch].wrapping_add(t.wrapping_mul(a[ch].wrapping_add(b[ch])));
            }
        }
        if len % 2 == 1 {
            let (t, a) = (self.taps[half], &win[half]);
            for ch in 0..6 {
                acc[ch] = acc[ch].wrapping_add(t.wrapping_mul(a[ch]));
            }
        }
        // The newest sample is at window index len-1; the output is aligned with `delay` before it.
        let newest = self.n_seg as i64 - 1;
        let aligned = newest - self.delay as i64;
        let t_us = if aligned >= 0 {
            self.t_hist[w + len - 1 - self.delay] as f64
        } else {
            self.t_seg_first_us as f64 + aligned as f64 * self.nominal_us
        };
        let t_s = t_us * 1e-6;
        let dt_s = match self.last_t_s {
            Some(prev) => t_s - prev,
            None => self.d as f64 * self.nominal_us * 1e-6,
        };
        self.last_t_s = Some(t_s);
        let s = self.inv_scale;
        // Counts (the filtered whole counts and any bridge's fraction).
        let f = std::mem::take(&mut self.pending_fraction);
        let n = |ch: usize| acc[ch] as f64 * s + f[ch];
        let dtheta = Vector3::new(n(0) * self.gyro_w_rad[0], n(1) * self.gyro_w_rad[1], n(2) * self.gyro_w_rad[2]);
        let mut dv = Vector3::new(n(3) * self.accel_w_m_s[0], n(4) * self.accel_w_m_s[1], n(5) * self.accel_w_m_s[2]);
        if let Some((inv, bias)) = &self.accel_comp {
            dv = inv * (dv - bias * dt_s);
        }
        let inc = NavIncrement {
            t_s,
            dt_s,
            dtheta_rad: dtheta,
            dv_m_s: dv,
            still: false,
            lost_samples: std::mem::take(&mut self.pending_lost),
            gap: std::mem::take(&mut self.pending_gap),
            gyro_valid: self.block_gyro_valid,
            lost_dtheta_var_rad2: Vector3::new(self.pending_var[0], self.pending_var[1], self.pending_var[2]),
            lost_dv_var_m2_s2: Vector3::new(self.pending_var[3], self.pending_var[4], self.pending_var[5]),
        };
        self.pending_var = [0.0; 6];
        self.block_gyro_valid = true;
        self.counters.increments += 1;
        self.still.push(inc, out);
    }

    /// Push zeros until every received count has left the delay line, then
    /// release all verdicts and reset for a new segment.
    fn end_segment(&mut self, out: &mut Vec<NavIncrement>) {
        if self.n_seg > 0 {
            let gv = self.prev.is_none_or(|p| p.gyro_valid);
            let t_last = self.t_hist[self.w + self.len - 1];
            // The last received sample is in every output up to len-1 samples
            // after it; later outputs would be all zeros.
            let mut z = 0usize;
            loop {
                let to_next = self.d - self.phase;
                if z + to_next > self.len - 1 {
                    break;
                }
                for _ in 0..to_next {
                    z += 1;
                    let t = t_last + (z as f64 * self.nominal_us) as i64;
                    self.ingest([0; 6], t, gv, out);
                }
            }
        }
        self.still.flush(out);
        self.hist.fill([0; 6]);
        self.t_hist.fill(0);
        self.w = 0;
        self.phase = 0;
        self.n_seg = 0;
        self.block_gyro_valid = true;
        self.recent.clear();
        self.received_run = 0;
        self.last_t_s = None;
    }
}
