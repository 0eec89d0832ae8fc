//! Stillness from the data alone.
//!
//! The dither-stripped increments are grouped into sub-windows (0.2 s by
//! default). A sub-window is *quiet* when its mean angular rate is below a
//! threshold (Earth rate, 0.004 deg/s, and absorber vibration of a few arcsec
//! are far below it; a 1 deg/s turn is far above) and its mean specific force
//! differs from the previous sub-window's by less than a threshold (a hand
//! carrying the unit, or a tilt, changes it). An increment is still only if
//! every sub-window within the margin before *and after* it is quiet: the
//! look-ahead is what keeps the first moments of a turn from being called
//! still, the look-behind the last moments. Latency is bounded by
//! `margin + sub-window`.

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::increment::NavIncrement;

#[derive(Debug, Clone)]
pub struct StillnessDetector {
    sub_len: usize,
    margin: usize,
    rate_thr_rad_s: f64,
    accel_thr_m_s2: f64,
    /// Increments waiting for their verdict, with their sub-window index.
    pending: VecDeque<(NavIncrement, u64)>,
    /// Quietness of recent sub-windows, `quiet[i]` is sub-window `quiet_base + i`.
    quiet: VecDeque<bool>,
    quiet_base: u64,
    /// The sub-window being filled.
    cur_index: u64,
    cur_n: usize,
    cur_dtheta: Vector3<f64>,
    cur_dv: Vector3<f64>,
    cur_dt: f64,
    cur_gyro_valid: bool,
    prev_f: Option<Vector3<f64>>,
    last_verdict: bool,
}

impl StillnessDetector {
    pub fn new(sub_len: usize, margin: usize, rate_thr_rad_s: f64, accel_thr_m_s2: f64) -> Self {
        Self {
            sub_len: sub_len.max(1),
            margin,
            rate_thr_rad_s,
            accel_thr_m_s2,
            pending: VecDeque::new(),
            quiet: VecDeque::new(),
            quiet_base: 0,
            cur_index: 0,
            cur_n: 0,
            cur_dtheta: Vector3::zeros(),
            cur_dv: Vector3::zeros(),
            cur_dt: 0.0,
            cur_gyro_valid: true,
            prev_f: None,
            last_verdict: false,
        }
    }

    /// The most recent verdict released.
    pub fn last_verdict(&self) -> bool {
        self.last_verdict
    }

    /// Increments held back for look-ahead.
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    pub fn push(&mut self, inc: NavIncrement, out: &mut Vec<NavIncrement>) {
        self.cur_dtheta += inc.dtheta_rad;
        self.cur_dv += inc.dv_m_s;
        self.cur_dt += inc.dt_s;
        self.cur_gyro_valid &= inc.gyro_valid;
        self.cur_n += 1;
        self.pending.push_back((inc, self.cur_index));
        if self.cur_n == self.sub_len {
            self.close_subwindow(out);
        }
    }

    fn close_subwindow(&mut self, out: &mut Vec<NavIncrement>) {
        let dt = self.cur_dt.max(1e-12);
        let f = self.cur_dv / dt;
        // With the gyros off (stage 1) only the specific force can tell.
        let rate_ok = !self.cur_gyro_valid || self.cur_dtheta.norm() / dt < self.rate_thr_rad_s;
        let accel_ok = self.prev_f.is_some_and(|p| (f - p).norm() < self.accel_thr_m_s2);
        self.prev_f = Some(f);
        self.quiet.push_back(rate_ok && accel_ok);
        let j = self.cur_index;
        self.cur_index += 1;
        self.cur_n = 0;
        self.cur_dtheta = Vector3::zeros();
        self.cur_dv = Vector3::zeros();
        self.cur_dt = 0.0;
        self.cur_gyro_valid = true;
        // Sub-window j - margin now has its full look-ahead.
        if j >= self.margin as u64 {
            let target = j - self.margin as u64;
            let lo = target.saturating_sub(self.margin as u64);
            let still = target >= self.margin as u64 && (lo..=j).all(|i| self.quiet_at(i));
            self.release(target, still, out);
            // Keep only what later verdicts still need.
            let keep_from = (target + 1).saturating_sub(self.margin as u64);
            while self.quiet_base < keep_from && !self.quiet.is_empty() {
                self.quiet.pop_front();
                self.quiet_base += 1;
            }
        }
    }

    fn quiet_at(&self, i: u64) -> bool {
        i >= self.quiet_base && self.quiet.get((i - self.quiet_base) as usize).copied().unwrap_or(false)
    }

    fn release(&mut self, upto: u64, still: bool, out: &mut Vec<NavIncrement>) {
        while let Some((_, idx)) = self.pending.front() {
            if *idx > upto {
                break;
            }
            let (mut inc, _) = self.pending.pop_front().expect("front exists");
            inc.still = still;
            self.last_verdict = still;
            out.push(inc);
        }
    }

    /// End of data (or of a segment before a gap): what has no full
    /// look-ahead is not called still.
    pub fn flush(&mut self, out: &mut Vec<NavIncrement>) {
        self.release(u64::MAX, false, out);
        *self = Self::new(self.sub_len, self.margin, self.rate_thr_rad_s, self.accel_thr_m_s2);
    }
}
