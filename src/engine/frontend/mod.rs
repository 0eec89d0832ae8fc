//! The signal front-end: raw pulse counts in, dither-free navigation
//! increments out.
//!
//! Per sample: the six integer counts go into a delay line. Every `D` samples
//! (`D = imu.sample_rate_hz / filter.nav_rate_hz`) one output increment is
//! the dot product of the last `L` counts with the combined filter
//! `c = h * ones(D)` (FIR, then sum over the decimation interval), all in
//! i64 on integer taps that sum to exactly `2^shift`: no rounding at all
//! until the final scaling to radians and m/s, so angle is conserved exactly
//! (every input count leaves through the outputs with total weight 1).
//! The same taps on all six channels give the same delay everywhere.
//! With dither stripping off (CAN: the unit strips it), `c = ones(D)`: a sum.
//!
//! Stage-1 accelerometer compensation is linear plus a bias, and the filter
//! has unity DC gain, so it is applied to the output increments:
//! `dv = (I + dKa + Ma)^-1 (dv_meas - bias dt)`.
//!
//! Lost samples: a seq gap (cross-checked against `t_us`) of up to
//! `filter.max_bridge_samples` is bridged with the current dither-free rate
//! (the last output increment), in whole counts, so the motion during the
//! gap is recovered as long as it did not change. What bridging *cannot*
//! recover: each lost 2 kHz frame took its dither increment with it (up to
//! hundreds of arcsec at the dither's peak velocity), and the dither is an
//! oscillation whose phase is not known, so the dither displacement across
//! the gap (bounded by twice the dither amplitude per gap) becomes a
//! permanent angle error. The engine counts lost samples per step and marks
//! a step degraded when there are too many. A longer gap ends the segment:
//! the filter is flushed (zero-padded so no received angle is lost), reset,
//! and the next increment carries `gap = true` so the engine re-aligns.
//!
//! Start-up: the delay line starts at zero, so the first `L / D` increments
//! of a segment are a filter transient; they fall in the stillness
//! detector's first sub-window and are never called still.

mod fir;
mod still;

#[cfg(test)]
mod tests;

use nalgebra::{Matrix3, Vector3};
use station_drivers::imu::{status, Sample};

use crate::config::Config;
use crate::result::AccelStage1Result;

pub use fir::{min_rejection_db, response, Fir};
pub use still::StillnessDetector;

const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;

#[derive(Debug, thiserror::Error)]
pub enum FrontEndError {
    #[error("filter.nav_rate_hz = {nav_hz} does not divide imu.sample_rate_hz = {fs_hz} by a whole number: choose a rate such as {suggest_hz} Hz")]
    Decimation { nav_hz: f64, fs_hz: f64, suggest_hz: f64 },
    #[error("dither FIR: {0}")]
    Fir(String),
    #[error("the stage-1 accelerometer parameters are unusable ((I + dK + M) is singular or not finite): re-run stage 1 for this unit")]
    AccelComp,
}

/// One navigation increment (contract: CONTRACTS.md, engine front-end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavIncrement {
    /// IMU time (unwrapped, s) at the end of the interval, FIR delay removed.
    pub t_s: f64,
    pub dt_s: f64,
    /// Measured angle increment over `dt_s`, body axes (nominal pulse weights).
    pub dtheta_rad: Vector3<f64>,
    /// Measured velocity increment of specific force over `dt_s`, body axes
    /// (stage-1 compensation applied when given).
    pub dv_m_s: Vector3<f64>,
    pub still: bool,
    /// Samples lost (and bridged, or skipped by a gap) just before this increment.
    pub lost_samples: u32,
    /// A gap too long to bridge preceded this increment: re-align.
    pub gap: bool,
    /// Every sample in the interval had the three gyro-valid bits set.
    pub gyro_valid: bool,
}

/// What the front-end has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrontEndCounters {
    pub samples: u64,
    pub increments: u64,
    pub lost_samples: u64,
    pub bridged_samples: u64,
    /// Gaps too long to bridge (each ends a segment).
    pub gaps: u64,
    pub duplicates: u64,
    /// `t_us` steps that disagree with `seq` (seq was trusted).
    pub clock_jumps: u64,
}

#[derive(Debug, Clone, Copy)]
struct Prev {
    seq: u16,
    t_us: u32,
    t_unw_us: i64,
    gyro_valid: bool,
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
    last_acc: [i64; 6],
    have_out: bool,
    pending_lost: u32,
    pending_gap: bool,
    last_t_s: Option<f64>,
    max_bridge: u64,
    still: StillnessDetector,
    counters: FrontEndCounters,
}

impl FrontEnd {
    pub fn new(cfg: &Config, accel_comp: Option<&AccelStage1Result>) -> Result<Self, FrontEndError> {
        let fs = cfg.imu.sample_rate_hz;
        let nav = cfg.filter.nav_rate_hz;
        let ratio = fs / nav;
        let d = ratio.round();
        if !(d >= 1.0 && (ratio - d).abs() < 1e-9 * ratio.max(1.0)) {
            let suggest_hz = fs / d.max(1.0);
            return Err(FrontEndError::Decimation { nav_hz: nav, fs_hz: fs, suggest_hz });
        }
        let d = d as usize;
        let (fir, taps, shift, delay) = if cfg.interface.strip_dither() {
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
            last_acc: [0; 6],
            have_out: false,
            pending_lost: 0,
            pending_gap: false,
            last_t_s: None,
            max_bridge: f.max_bridge_samples as u64,
            still: StillnessDetector::new(sub_len, margin, f.still_rate_deg_s.to_radians(), f.still_accel_change_m_s2),
            counters: FrontEndCounters::default(),
        })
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
        let t_unw = match self.prev {
            None => s.t_us as i64,
            Some(p) => {
                let dseq = s.seq.wrapping_sub(p.seq) as i64;
                if dseq == 0 {
                    self.counters.duplicates += 1;
                    return;
                }
                let dt_us = s.t_us.wrapping_sub(p.t_us) as i64;
                let steps = if dseq == 1 && (dt_us as f64 - self.nominal_us).abs() < 0.5 * self.nominal_us {
                    1
                } else {
                    (dt_us as f64 / self.nominal_us).round() as i64
                };
                // seq wraps every 65536 samples; the clock tells a wrap-sized loss.
                let long_by_time = steps > dseq + 32768;
                let consistent = (steps - dseq).abs() <= 2 || long_by_time;
                if !consistent {
                    self.counters.clock_jumps += 1;
                }
                let t_unw =
                    if consistent { p.t_unw_us + dt_us } else { p.t_unw_us + (dseq as f64 * self.nominal_us) as i64 };
                let lost = if long_by_time { steps - 1 } else { dseq - 1 };
                if lost > 0 {
                    self.counters.lost_samples += lost as u64;
                    let lost_u32 = u32::try_from(lost).unwrap_or(u32::MAX);
                    // dseq > 32768 is more likely seq going backwards: a new segment either way.
                    if (lost as u64) <= self.max_bridge && !long_by_time && dseq <= 32768 {
                        self.pending_lost = self.pending_lost.saturating_add(lost_u32);
                        self.bridge(lost as usize, p, t_unw, out);
                    } else {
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
        let c = [
            s.gyro_counts[0] as i64,
            s.gyro_counts[1] as i64,
            s.gyro_counts[2] as i64,
            s.accel_counts[0] as i64,
            s.accel_counts[1] as i64,
            s.accel_counts[2] as i64,
        ];
        self.ingest(c, t_unw, gyro_valid, out);
    }

    /// End of data: emit everything still in the delay line (zero-padded, so
    /// every received count is accounted for) and release all verdicts.
    pub fn flush(&mut self, out: &mut Vec<NavIncrement>) {
        self.end_segment(out);
        self.prev = None;
    }

    /// Fill `m` lost samples with the current dither-free rate, whole counts.
    fn bridge(&mut self, m: usize, p: Prev, t_next_us: i64, out: &mut Vec<NavIncrement>) {
        let mut totals = [0i64; 6];
        for (ch, total) in totals.iter_mut().enumerate() {
            let (num, den): (i128, i128) = if self.have_out {
                (self.last_acc[ch] as i128 * m as i128, ((1i128 << self.shift()) * self.d as i128))
            } else {
                let k = (self.n_seg as usize).min(self.len);
                let win = &self.hist[self.w + self.len - k..self.w + self.len];
                (win.iter().map(|v| v[ch] as i128).sum::<i128>() * m as i128, k.max(1) as i128)
            };
            // Round half away from zero; integer so that bridging is deterministic.
            let q = (2 * num + num.signum() * den) / (2 * den);
            *total = q.clamp(i32::MIN as i128 * m as i128, i32::MAX as i128 * m as i128) as i64;
        }
        self.counters.bridged_samples += m as u64;
        for i in 0..m {
            let mut c = [0i64; 6];
            for ch in 0..6 {
                let (a, b) = (totals[ch] * (i as i64 + 1), totals[ch] * i as i64);
                c[ch] = a.div_euclid(m as i64) - b.div_euclid(m as i64);
            }
            let t = p.t_unw_us + (t_next_us - p.t_unw_us) * (i as i64 + 1) / (m as i64 + 1);
            self.ingest(c, t, p.gyro_valid, out);
        }
    }

    fn shift(&self) -> u32 {
        self.fir.as_ref().map_or(0, |f| f.shift)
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
        let dtheta = Vector3::new(
            acc[0] as f64 * s * self.gyro_w_rad[0],
            acc[1] as f64 * s * self.gyro_w_rad[1],
            acc[2] as f64 * s * self.gyro_w_rad[2],
        );
        let mut dv = Vector3::new(
            acc[3] as f64 * s * self.accel_w_m_s[0],
            acc[4] as f64 * s * self.accel_w_m_s[1],
            acc[5] as f64 * s * self.accel_w_m_s[2],
        );
        if let Some((inv, bias)) = &self.accel_comp {
            dv = inv * (dv - bias * dt_s);
        }
        self.last_acc = acc;
        self.have_out = true;
        let inc = NavIncrement {
            t_s,
            dt_s,
            dtheta_rad: dtheta,
            dv_m_s: dv,
            still: false,
            lost_samples: std::mem::take(&mut self.pending_lost),
            gap: std::mem::take(&mut self.pending_gap),
            gyro_valid: self.block_gyro_valid,
        };
        self.block_gyro_valid = true;
        self.counters.increments += 1;
        self.still.push(inc, out);
    }

    /// Push zeros until every received count has left the delay line, then
    /// release all verdicts and reset for a new segment.
    fn end_segment(&mut self, out: &mut Vec<NavIncrement>) {
        if self.n_seg > 0 {
            let gv = self.prev.map_or(true, |p| p.gyro_valid);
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
        self.have_out = false;
        self.last_t_s = None;
    }
}
