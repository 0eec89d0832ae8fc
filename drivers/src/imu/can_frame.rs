//! The CAN frame codec (docs/icd.md section 2), no I/O: frames in, samples
//! out, and samples to frames for the simulator and tests.
//!
//! Three 8-byte frames per sample at ids base+0..2, byte 0 of each the
//! sample's `seq & 0xFF`; base+3 (every 100th sample) carries temperature
//! and the IMU clock. [`CanAssembler`] completes a sample when base+0..2 of
//! one `seq` byte have arrived (in any order), drops and counts an
//! incomplete one, unwraps the 8-bit `seq` into [`Sample::seq`] (a gap of
//! 256 or more told apart from a wrap by the receive times), and gives every
//! sample an IMU time: the base+3 clock, extrapolated between base+3 frames
//! at the sample interval the clock itself shows.

use std::collections::VecDeque;

use serde::Serialize;

use super::sample::Sample;

/// One received classic CAN frame with its receive time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxFrame {
    /// Receive time, microseconds (candump's clock: Unix time, or any
    /// monotonic origin for live sockets). Only differences are used.
    pub rx_time_us: i64,
    /// 11-bit id, or 29-bit when `extended`.
    pub id: u32,
    pub extended: bool,
    /// Data length, 0..=8.
    pub len: u8,
    pub data: [u8; 8],
}

impl RxFrame {
    /// A standard-id data frame of 8 bytes.
    pub fn standard(rx_time_us: i64, id: u16, data: [u8; 8]) -> Self {
        Self { rx_time_us, id: u32::from(id), extended: false, len: 8, data }
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

// ---------------------------------------------------------------------------
// Encoding (tests and the simulator).

const I24_MIN: i32 = -(1 << 23);
const I24_MAX: i32 = (1 << 23) - 1;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CanEncodeError {
    #[error("{field} = {value} does not fit the 24-bit CAN field (docs/icd.md section 2: at most 8388607 counts per sample)")]
    OutOfRange { field: &'static str, value: i32 },
}

/// The frames of one sample: base+0..2, and base+3 when it carries the time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanSampleFrames {
    frames: [(u16, [u8; 8]); 4],
    len: usize,
}

impl CanSampleFrames {
    /// (id, data) in the order the unit sends them.
    pub fn frames(&self) -> &[(u16, [u8; 8])] {
        &self.frames[..self.len]
    }

    /// As received frames at one receive time.
    pub fn rx(&self, rx_time_us: i64) -> impl Iterator<Item = RxFrame> + '_ {
        self.frames().iter().map(move |&(id, data)| RxFrame::standard(rx_time_us, id, data))
    }
}

/// Whether the unit sends base+3 with sample `seq` (every 100th sample).
pub fn carries_time(seq: u64) -> bool {
    seq.is_multiple_of(100)
}

fn put_i24(out: &mut [u8], v: i32, field: &'static str) -> Result<(), CanEncodeError> {
    if !(I24_MIN..=I24_MAX).contains(&v) {
        return Err(CanEncodeError::OutOfRange { field, value: v });
    }
    out[..3].copy_from_slice(&v.to_le_bytes()[..3]);
    Ok(())
}

#[inline]
fn get_i24(b: &[u8]) -> i32 {
    // Sign-extend from bit 23.
    (i32::from_le_bytes([b[0], b[1], b[2], 0]) << 8) >> 8
}

/// The CAN frames of `s` (docs/icd.md section 2), ids from `id_base`.
pub fn encode_can_sample(s: &Sample, id_base: u16, with_time: bool) -> Result<CanSampleFrames, CanEncodeError> {
    let q = s.seq as u8;
    let [st_lo, st_hi] = s.status.to_le_bytes();
    let mut f0 = [q, 0, 0, 0, 0, 0, 0, st_lo];
    put_i24(&mut f0[1..4], s.gyro_counts[0], "gyro x")?;
    put_i24(&mut f0[4..7], s.gyro_counts[1], "gyro y")?;
    let mut f1 = [q, 0, 0, 0, 0, 0, 0, st_hi];
    put_i24(&mut f1[1..4], s.gyro_counts[2], "gyro z")?;
    put_i24(&mut f1[4..7], s.accel_counts[0], "accel x")?;
    let mut f2 = [q, 0, 0, 0, 0, 0, 0, 0];
    put_i24(&mut f2[1..4], s.accel_counts[1], "accel y")?;
    put_i24(&mut f2[4..7], s.accel_counts[2], "accel z")?;
    let mut f3 = [q, 0, 0, 0, 0, 0, 0, 0];
    f3[1..3].copy_from_slice(&s.temp_centi_c.to_le_bytes());
    f3[3..7].copy_from_slice(&s.t_us.to_le_bytes());
    let base = id_base;
    Ok(CanSampleFrames {
        frames: [(base, f0), (base + 1, f1), (base + 2, f2), (base + 3, f3)],
        len: if with_time { 4 } else { 3 },
    })
}

// ---------------------------------------------------------------------------
// Assembly.

/// docs/icd.md section 2 counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CanCounters {
    /// Complete samples.
    pub frames: u64,
    /// Samples with base+0..2 not all present (dropped).
    pub incomplete_samples: u64,
    /// The incomplete samples plus those missing from `seq` gaps.
    pub lost_samples: u64,
    /// All CAN frames seen.
    pub can_frames: u64,
    /// Frames with other ids, extended ids, or too short.
    pub ignored_frames: u64,
    /// A repeat of a part of a sample already complete (ignored).
    pub duplicate_frames: u64,
    /// base+3 time frames used.
    pub time_frames: u64,
}

#[derive(Debug, Clone, Copy)]
struct Partial {
    seq8: u8,
    have: u8,
    parts: [[u8; 8]; 3],
    rx_time_us: i64,
    time: Option<(i16, u32)>,
}

#[derive(Debug, Clone, Copy)]
struct Done {
    seq8: u8,
    unwrapped: u64,
    rx_time_us: i64,
}

/// A sample waiting for its IMU time.
#[derive(Debug, Clone, Copy)]
struct Held {
    unwrapped: u64,
    sample: Sample,
}

/// How many samples wait for the first base+3 before the receive clock stands in.
const HOLD_MAX: usize = 400;

/// Assembles samples from CAN frames. See the module docs.
#[derive(Debug, Clone)]
pub struct CanAssembler {
    id_base: u16,
    nominal_dt_us: f64,
    dt_us: f64,
    cur: Option<Partial>,
    early_time: Option<(u8, i16, u32)>,
    last: Option<Done>,
    incomplete_since_done: u64,
    /// (unwrapped seq, t_us) of the latest base+3.
    anchor: Option<(u64, u32)>,
    temp: i16,
    held: VecDeque<Held>,
    counters: CanCounters,
    warned_no_time: bool,
}

impl CanAssembler {
    /// `sample_rate_hz`: the nominal rate (`imu.sample_rate_hz`), used until
    /// the unit's own clock shows the interval.
    pub fn new(id_base: u16, sample_rate_hz: f64) -> Self {
        let rate = if sample_rate_hz.is_finite() && sample_rate_hz > 0.0 { sample_rate_hz } else { 500.0 };
        let dt = 1e6 / rate;
        Self {
            id_base,
            nominal_dt_us: dt,
            dt_us: dt,
            cur: None,
            early_time: None,
            last: None,
            incomplete_since_done: 0,
            anchor: None,
            temp: 0,
            held: VecDeque::new(),
            counters: CanCounters::default(),
            warned_no_time: false,
        }
    }

    pub fn counters(&self) -> CanCounters {
        self.counters
    }

    /// The sample interval in use, microseconds.
    pub fn sample_interval_us(&self) -> f64 {
        self.dt_us
    }

    /// Feed one received frame; `out` gets every completed sample, in order.
    pub fn push(&mut self, f: &RxFrame, out: &mut impl FnMut(Sample)) {
        self.counters.can_frames += 1;
        let base = u32::from(self.id_base);
        if f.extended || f.id < base || f.id > base + 3 || f.len < 7 {
            self.counters.ignored_frames += 1;
            return;
        }
        let part = (f.id - base) as usize;
        let seq8 = f.data[0];
        if part == 3 {
            self.time_frame(seq8, f, out);
            return;
        }
        if part < 2 && f.len < 8 {
            // base+0 and base+1 carry status in byte 7.
            self.counters.ignored_frames += 1;
            return;
        }
        if let Some(c) = self.cur {
            if c.seq8 != seq8 {
                self.drop_current();
            }
        }
        if self.cur.is_none() {
            if let Some(d) = self.last {
                // A repeat of the sample just completed, not a new one 256 later.
                if d.seq8 == seq8 && (f.rx_time_us.saturating_sub(d.rx_time_us) as f64) < 128.0 * self.dt_us {
                    self.counters.duplicate_frames += 1;
                    return;
                }
            }
            // A time frame that came first belongs to the next sample only.
            let time = match self.early_time.take() {
                Some((q, temp, t)) if q == seq8 => Some((temp, t)),
                _ => None,
            };
            self.cur = Some(Partial { seq8, have: 0, parts: [[0; 8]; 3], rx_time_us: f.rx_time_us, time });
        }
        let Some(c) = self.cur.as_mut() else { return };
        c.have |= 1 << part;
        c.parts[part] = f.data;
        if c.have == 0b111 {
            let c = *c;
            self.cur = None;
            self.complete(c, out);
        }
    }

    fn drop_current(&mut self) {
        if self.cur.take().is_some() {
            self.counters.incomplete_samples += 1;
            self.incomplete_since_done += 1;
        }
    }

    fn time_frame(&mut self, seq8: u8, f: &RxFrame, out: &mut impl FnMut(Sample)) {
        let temp = i16::from_le_bytes([f.data[1], f.data[2]]);
        let t_us = u32::from_le_bytes([f.data[3], f.data[4], f.data[5], f.data[6]]);
        self.counters.time_frames += 1;
        match (self.cur.as_mut(), self.last) {
            (Some(c), _) if c.seq8 == seq8 => c.time = Some((temp, t_us)),
            // After its sample completed: re-anchor the clock for the next ones.
            (_, Some(d))
                if d.seq8 == seq8 && (f.rx_time_us.saturating_sub(d.rx_time_us) as f64) < 128.0 * self.dt_us =>
            {
                self.set_anchor(d.unwrapped, temp, t_us, out)
            }
            // Before any of its sample's frames.
            _ => self.early_time = Some((seq8, temp, t_us)),
        }
    }

    fn set_anchor(&mut self, unwrapped: u64, temp: i16, t_us: u32, out: &mut impl FnMut(Sample)) {
        if let Some((u0, t0)) = self.anchor {
            if unwrapped > u0 {
                let dt = f64::from(t_us.wrapping_sub(t0)) / (unwrapped - u0) as f64;
                // A clock that disagrees wildly with the nominal rate (a unit
                // reset) is not an interval measurement.
                if dt > 0.5 * self.nominal_dt_us && dt < 2.0 * self.nominal_dt_us {
                    self.dt_us = dt;
                }
            }
        }
        self.anchor = Some((unwrapped, t_us));
        self.temp = temp;
        self.release_held(out);
    }

    fn time_of(&self, unwrapped: u64) -> u32 {
        let Some((u0, t0)) = self.anchor else { return 0 };
        let steps = unwrapped as f64 - u0 as f64;
        let offset = (steps * self.dt_us).round() as i128;
        (i128::from(t0) + offset).rem_euclid(1 << 32) as u32
    }

    fn release_held(&mut self, out: &mut impl FnMut(Sample)) {
        while let Some(mut h) = self.held.pop_front() {
            h.sample.t_us = self.time_of(h.unwrapped);
            h.sample.temp_centi_c = self.temp;
            out(h.sample);
        }
    }

    fn complete(&mut self, c: Partial, out: &mut impl FnMut(Sample)) {
        let unwrapped = match self.last {
            None => {
                // Incomplete samples before the first complete one are in no gap.
                self.counters.lost_samples += self.incomplete_since_done;
                u64::from(c.seq8)
            }
            Some(d) => {
                let mut step = u64::from(c.seq8.wrapping_sub(d.seq8));
                if step == 0 {
                    step = 256;
                }
                // The receive clock says how many samples really passed.
                let elapsed_us = c.rx_time_us.saturating_sub(d.rx_time_us).max(0) as f64;
                let est = elapsed_us / self.dt_us;
                // Capped: a receive clock that jumps by years is not a gap.
                let wraps = ((est - step as f64) / 256.0).round().clamp(0.0, 1e9) as u64;
                step += 256 * wraps;
                self.counters.lost_samples = self.counters.lost_samples.saturating_add(step - 1);
                d.unwrapped.saturating_add(step)
            }
        };
        self.incomplete_since_done = 0;
        self.last = Some(Done { seq8: c.seq8, unwrapped, rx_time_us: c.rx_time_us });
        self.counters.frames += 1;
        let [p0, p1, p2] = c.parts;
        let sample = Sample {
            seq: unwrapped as u16,
            t_us: 0,
            gyro_counts: [get_i24(&p0[1..4]), get_i24(&p0[4..7]), get_i24(&p1[1..4])],
            accel_counts: [get_i24(&p1[4..7]), get_i24(&p2[1..4]), get_i24(&p2[4..7])],
            temp_centi_c: 0,
            status: u16::from_le_bytes([p0[7], p1[7]]),
        };
        if let Some((temp, t_us)) = c.time {
            self.held.push_back(Held { unwrapped, sample });
            self.set_anchor(unwrapped, temp, t_us, out);
            return;
        }
        if self.anchor.is_none() {
            self.held.push_back(Held { unwrapped, sample });
            if self.held.len() > HOLD_MAX {
                self.clock_from_receive_time(out);
            }
            return;
        }
        let mut s = sample;
        s.t_us = self.time_of(unwrapped);
        s.temp_centi_c = self.temp;
        out(s);
    }

    /// No base+3 seen: stand the receive clock in for the IMU clock.
    fn clock_from_receive_time(&mut self, out: &mut impl FnMut(Sample)) {
        if !self.warned_no_time {
            tracing::warn!(
                "CAN: no time frame (id base+3) in {} samples; using receive times for the IMU clock",
                self.held.len()
            );
            self.warned_no_time = true;
        }
        if let (Some(first), Some(last)) = (self.held.front(), self.last) {
            let t0 = last.rx_time_us.saturating_sub(((last.unwrapped - first.unwrapped) as f64 * self.dt_us) as i64);
            self.anchor = Some((first.unwrapped, t0.rem_euclid(1 << 32) as u32));
        }
        self.release_held(out);
    }

    /// End of data: drop an incomplete sample, release held samples.
    pub fn finish(&mut self, out: &mut impl FnMut(Sample)) {
        self.drop_current();
        self.counters.lost_samples += self.incomplete_since_done;
        self.incomplete_since_done = 0;
        if !self.held.is_empty() {
            if self.anchor.is_some() {
                self.release_held(out);
            } else {
                self.clock_from_receive_time(out);
            }
        }
    }
}
