//! Fault injection for tests: dropped samples, corrupted bytes, garbage
//! bursts. All off by default; every injected fault is counted so a test
//! can compare what the decoder saw with what was injected.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::config::SimFaultConfig;
use super::draw;

/// What was injected so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct InjectedFaults {
    pub dropped_samples: u64,
    pub corrupted_frames: u64,
    pub garbage_bursts: u64,
    pub garbage_bytes: u64,
}

/// Decides, sample by sample, which faults to inject. Deterministic given the seed.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    cfg: SimFaultConfig,
    sample_rate_hz: f64,
    rng: ChaCha8Rng,
    /// Samples still to drop in the current burst.
    burst_left: u32,
    pub counts: InjectedFaults,
}

impl FaultInjector {
    pub fn new(cfg: &SimFaultConfig, sample_rate_hz: f64, seed: u64) -> Self {
        Self {
            cfg: cfg.clone(),
            sample_rate_hz,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xfa17_0000_0000_0005),
            burst_left: 0,
            counts: InjectedFaults::default(),
        }
    }

    /// Should this sample be lost? (Its `seq` is then missing downstream.)
    pub fn drop_sample(&mut self) -> bool {
        if self.burst_left > 0 {
            self.burst_left -= 1;
            self.counts.dropped_samples += 1;
            return true;
        }
        // No draw when bursts are off: seeded runs without them are unchanged.
        let per_sample = self.cfg.drop_bursts_per_min / 60.0 / self.sample_rate_hz;
        if per_sample > 0.0 && self.cfg.drop_burst_samples > 0 && self.rng.random::<f64>() < per_sample {
            self.burst_left = self.cfg.drop_burst_samples - 1;
            self.counts.dropped_samples += 1;
            return true;
        }
        let p = self.cfg.drop_probability;
        if p > 0.0 && self.rng.random::<f64>() < p {
            self.counts.dropped_samples += 1;
            true
        } else {
            false
        }
    }

    /// Byte-level faults on one encoded frame, appended to `out`: maybe a
    /// garbage burst before it, maybe one corrupted byte inside it.
    ///
    /// A corrupted byte is past sync, type and len and never becomes a sync
    /// byte, so exactly one CRC error results; garbage never contains the sync byte
    /// 0xAA, so it cannot fake or hide a frame.
    pub fn emit_frame(&mut self, frame: &[u8], out: &mut Vec<u8>) {
        let per_sample = self.cfg.garbage_bursts_per_min / 60.0 / self.sample_rate_hz;
        if per_sample > 0.0 && self.cfg.garbage_burst_bytes > 0 && self.rng.random::<f64>() < per_sample {
            let n = self.cfg.garbage_burst_bytes;
            for _ in 0..n {
                let b = self.rng.random::<u8>();
                out.push(if b == 0xAA { 0x5A } else { b });
            }
            self.counts.garbage_bursts += 1;
            self.counts.garbage_bytes += n as u64;
        }
        let start = out.len();
        out.extend_from_slice(frame);
        let p = self.cfg.corrupt_probability;
        if p > 0.0 && frame.len() > 4 && self.rng.random::<f64>() < p {
            // Past sync, type and len: a payload or CRC byte.
            let i = draw::index_in(&mut self.rng, 4, frame.len());
            // Never write a sync byte: a fake sync could add a second CRC error.
            let mut v = out[start + i] ^ draw::byte_in(&mut self.rng, 1, 255);
            while v == 0xAA || v == 0x55 || v == out[start + i] {
                v = v.wrapping_add(1);
            }
            out[start + i] = v;
            self.counts.corrupted_frames += 1;
        }
    }
}
