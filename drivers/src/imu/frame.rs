//! The docs/icd.md section 1 frame codec: no I/O, no allocation per frame.
//!
//! Envelope of every frame type: `AA 55 | type | len | len payload bytes | crc`,
//! the CRC-16/CCITT-FALSE (little-endian on the wire) over type, len and
//! payload. Type 1 is the inertial sample, `len` 34, 40 bytes in all.
//!
//! [`FrameDecoder`] finds sync anywhere in a byte stream and accepts any
//! chunking: it decides a byte only once it has every byte the decision
//! needs, so byte-by-byte feeding gives exactly what a whole file gives.
//! After a failed check (CRC, or a type-1 `len` other than 34) it resumes
//! one byte after the failed sync, because a good frame may start inside a
//! bad frame's window.

use serde::{Deserialize, Serialize};

use super::sample::Sample;

/// The two sync bytes that start every frame.
pub const SYNC: [u8; 2] = [0xAA, 0x55];
/// Frame type of an inertial sample.
pub const TYPE_SAMPLE: u8 = 0x01;
/// `len` of a type-1 frame: bytes 4..38.
pub const SAMPLE_PAYLOAD_LEN: usize = 34;
/// Bytes of a type-1 frame on the wire.
pub const SAMPLE_FRAME_LEN: usize = 40;
/// Sync, type and len.
const HEADER_LEN: usize = 4;
const CRC_LEN: usize = 2;
/// The longest frame any `len` can announce.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + 255 + CRC_LEN;

/// Slice-by-8 tables for the non-reflected CRC-16, poly 0x1021.
/// `CRC_TABLES[k][v]` is the register contribution of byte `v` followed by
/// `k` more bytes.
static CRC_TABLES: [[u16; 256]; 8] = crc_tables();

const fn crc_tables() -> [[u16; 256]; 8] {
    let mut t = [[0u16; 256]; 8];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x1021 } else { crc << 1 };
            bit += 1;
        }
        t[0][i] = crc;
        i += 1;
    }
    let mut k = 1;
    while k < 8 {
        let mut i = 0;
        while i < 256 {
            let prev = t[k - 1][i];
            t[k][i] = (prev << 8) ^ t[0][(prev >> 8) as usize];
            i += 1;
        }
        k += 1;
    }
    t
}

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0).
pub fn crc16_ccitt_false(data: &[u8]) -> u16 {
    crc16_update(0xFFFF, data)
}

/// Continue a CRC-16/CCITT-FALSE register over more data.
pub fn crc16_update(mut crc: u16, data: &[u8]) -> u16 {
    let t = &CRC_TABLES;
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        let hi = (crc >> 8) as u8 ^ c[0];
        let lo = (crc & 0xFF) as u8 ^ c[1];
        crc = t[7][hi as usize]
            ^ t[6][lo as usize]
            ^ t[5][c[2] as usize]
            ^ t[4][c[3] as usize]
            ^ t[3][c[4] as usize]
            ^ t[2][c[5] as usize]
            ^ t[1][c[6] as usize]
            ^ t[0][c[7] as usize];
    }
    for &b in chunks.remainder() {
        crc = (crc << 8) ^ t[0][((crc >> 8) as u8 ^ b) as usize];
    }
    crc
}

/// The 40 bytes of a type-1 frame for `s`.
pub fn encode_sample(s: &Sample) -> [u8; SAMPLE_FRAME_LEN] {
    let mut f = [0u8; SAMPLE_FRAME_LEN];
    f[0] = SYNC[0];
    f[1] = SYNC[1];
    f[2] = TYPE_SAMPLE;
    f[3] = SAMPLE_PAYLOAD_LEN as u8;
    f[4..6].copy_from_slice(&s.seq.to_le_bytes());
    f[6..10].copy_from_slice(&s.t_us.to_le_bytes());
    for i in 0..3 {
        f[10 + 4 * i..14 + 4 * i].copy_from_slice(&s.gyro_counts[i].to_le_bytes());
        f[22 + 4 * i..26 + 4 * i].copy_from_slice(&s.accel_counts[i].to_le_bytes());
    }
    f[34..36].copy_from_slice(&s.temp_centi_c.to_le_bytes());
    f[36..38].copy_from_slice(&s.status.to_le_bytes());
    let crc = crc16_ccitt_false(&f[2..38]);
    f[38..40].copy_from_slice(&crc.to_le_bytes());
    f
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("a frame payload is at most 255 bytes, got {0}")]
    PayloadTooLong(usize),
}

/// Append a frame of any type (for tests and the simulator: status or
/// vendor frames a reader must skip by `len`).
pub fn encode_frame(frame_type: u8, payload: &[u8], out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let len = u8::try_from(payload.len()).map_err(|_| EncodeError::PayloadTooLong(payload.len()))?;
    let start = out.len();
    out.extend_from_slice(&[SYNC[0], SYNC[1], frame_type, len]);
    out.extend_from_slice(payload);
    let crc = crc16_ccitt_false(&out[start + 2..]);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(())
}

#[inline]
fn le_i32(b: &[u8; SAMPLE_FRAME_LEN], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The sample in a type-1 frame whose envelope and CRC were checked.
#[inline]
fn sample_of(f: &[u8; SAMPLE_FRAME_LEN]) -> Sample {
    Sample {
        seq: u16::from_le_bytes([f[4], f[5]]),
        t_us: u32::from_le_bytes([f[6], f[7], f[8], f[9]]),
        gyro_counts: [le_i32(f, 10), le_i32(f, 14), le_i32(f, 18)],
        accel_counts: [le_i32(f, 22), le_i32(f, 26), le_i32(f, 30)],
        temp_centi_c: i16::from_le_bytes([f[34], f[35]]),
        status: u16::from_le_bytes([f[36], f[37]]),
    }
}

/// The docs/icd.md section 1 integrity counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DecodeCounters {
    /// Good type-1 frames.
    pub frames: u64,
    /// Syncs whose frame (any type) fails its CRC.
    pub crc_errors: u64,
    /// Type-1 syncs with a `len` other than 34.
    pub len_errors: u64,
    /// Sum of forward `seq` gaps between consecutive good frames, modulo 65536.
    pub lost_samples: u64,
    /// Good frames (any type) preceded by skipped bytes.
    pub resyncs: u64,
    /// Bytes not part of any good frame.
    pub bytes_skipped: u64,
    /// Good frames of other types, skipped by `len` (not in docs/icd.md section 1).
    pub other_frames: u64,
}

/// Everything but the carried-over bytes, so a scan can borrow both.
#[derive(Debug, Clone, Default)]
struct State {
    counters: DecodeCounters,
    last_seq: Option<u16>,
    skipped_since_frame: bool,
}

impl State {
    #[inline]
    fn skip(&mut self, n: usize) {
        self.counters.bytes_skipped += n as u64;
        self.skipped_since_frame = true;
    }

    #[inline]
    fn good_frame(&mut self) {
        if self.skipped_since_frame {
            self.counters.resyncs += 1;
            self.skipped_since_frame = false;
        }
    }

    #[inline]
    fn sample(&mut self, f: &[u8; SAMPLE_FRAME_LEN], out: &mut impl FnMut(Sample)) {
        self.good_frame();
        let s = sample_of(f);
        if let Some(prev) = self.last_seq {
            self.counters.lost_samples += u64::from(s.seq.wrapping_sub(prev).wrapping_sub(1));
        }
        self.last_seq = Some(s.seq);
        self.counters.frames += 1;
        out(s);
    }

    /// Decide as much of `buf` as its bytes allow; returns how many leading
    /// bytes are decided. The rest (shorter than [`MAX_FRAME_LEN`]) must be
    /// offered again with more bytes behind it. With `eof`, every byte is
    /// decided: a frame cut off by the end fails like a bad one.
    fn scan(&mut self, buf: &[u8], eof: bool, out: &mut impl FnMut(Sample)) -> usize {
        let n = buf.len();
        let mut pos = 0;
        loop {
            // Fast path: a type-1 frame right here (the steady state).
            if let Some(f) = buf.get(pos..).and_then(|b| b.first_chunk::<SAMPLE_FRAME_LEN>()) {
                if f[0] == SYNC[0] && f[1] == SYNC[1] && f[2] == TYPE_SAMPLE && f[3] == SAMPLE_PAYLOAD_LEN as u8 {
                    if crc16_ccitt_false(&f[2..38]) == u16::from_le_bytes([f[38], f[39]]) {
                        self.sample(f, out);
                        pos += SAMPLE_FRAME_LEN;
                    } else {
                        self.counters.crc_errors += 1;
                        self.skip(1);
                        pos += 1;
                    }
                    continue;
                }
            }
            if pos >= n {
                return n;
            }
            if buf[pos] != SYNC[0] {
                match buf[pos + 1..].iter().position(|&b| b == SYNC[0]) {
                    Some(i) => {
                        self.skip(i + 1);
                        pos += i + 1;
                        continue;
                    }
                    None => {
                        self.skip(n - pos);
                        return n;
                    }
                }
            }
            // buf[pos] is 0xAA.
            let Some(&second) = buf.get(pos + 1) else {
                if eof {
                    self.skip(1);
                    return n;
                }
                return pos;
            };
            if second != SYNC[1] {
                self.skip(1);
                pos += 1;
                continue;
            }
            if pos + HEADER_LEN > n {
                if eof {
                    self.skip(1);
                    pos += 1;
                    continue;
                }
                return pos;
            }
            let frame_type = buf[pos + 2];
            let len = usize::from(buf[pos + 3]);
            if frame_type == TYPE_SAMPLE && len != SAMPLE_PAYLOAD_LEN {
                self.counters.len_errors += 1;
                self.skip(1);
                pos += 1;
                continue;
            }
            let total = HEADER_LEN + len + CRC_LEN;
            let Some(frame) = buf.get(pos..pos + total) else {
                if eof {
                    self.skip(1);
                    pos += 1;
                    continue;
                }
                return pos;
            };
            let crc_at = HEADER_LEN + len;
            if crc16_ccitt_false(&frame[2..crc_at]) != u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]) {
                self.counters.crc_errors += 1;
                self.skip(1);
                pos += 1;
                continue;
            }
            // A good type-1 frame is taken by the fast path above.
            self.good_frame();
            self.counters.other_frames += 1;
            pos += total;
        }
    }
}

/// Carried-over bytes: an undecided tail is always shorter than a frame,
/// and one more frame's worth is appended before the next decision.
const PENDING_CAP: usize = 4 * MAX_FRAME_LEN;

/// Streaming docs/icd.md section 1 decoder. See the module docs.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    state: State,
    pending: [u8; PENDING_CAP],
    pending_len: usize,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self { state: State::default(), pending: [0; PENDING_CAP], pending_len: 0 }
    }

    /// Feed the next bytes of the stream; `out` gets every good sample, in order.
    pub fn push(&mut self, mut bytes: &[u8], out: &mut impl FnMut(Sample)) {
        // First finish the tail of the last push, through the small buffer.
        while self.pending_len > 0 && !bytes.is_empty() {
            let old = self.pending_len;
            let k = bytes.len().min(PENDING_CAP - old);
            self.pending[old..old + k].copy_from_slice(&bytes[..k]);
            let len = old + k;
            let decided = self.state.scan(&self.pending[..len], false, out);
            if decided >= old {
                // The undecided part lies in `bytes`: go on from there, in place.
                self.pending_len = 0;
                bytes = &bytes[decided - old..];
            } else {
                self.pending.copy_within(decided..len, 0);
                self.pending_len = len - decided;
                bytes = &bytes[k..];
            }
        }
        if self.pending_len == 0 && !bytes.is_empty() {
            let decided = self.state.scan(bytes, false, out);
            let rest = &bytes[decided..];
            self.pending[..rest.len()].copy_from_slice(rest);
            self.pending_len = rest.len();
        }
    }

    /// The stream has ended: decide the carried-over bytes (a frame cut off
    /// by the end counts as skipped bytes). The decoder stays usable.
    pub fn finish(&mut self, out: &mut impl FnMut(Sample)) {
        let len = self.pending_len;
        self.pending_len = 0;
        let decided = self.state.scan(&self.pending[..len], true, out);
        debug_assert_eq!(decided, len);
    }

    /// Bytes held back waiting for the rest of a possible frame.
    pub fn pending_bytes(&self) -> usize {
        self.pending_len
    }

    pub fn counters(&self) -> DecodeCounters {
        self.state.counters
    }

    /// `seq` of the last good sample, if any.
    pub fn last_seq(&self) -> Option<u16> {
        self.state.last_seq
    }

    /// Decode a whole buffer (a capture in memory): samples and counters.
    pub fn decode_all(bytes: &[u8]) -> (Vec<Sample>, DecodeCounters) {
        let mut d = Self::new();
        let mut samples = Vec::with_capacity(bytes.len() / SAMPLE_FRAME_LEN);
        d.push(bytes, &mut |s| samples.push(s));
        d.finish(&mut |s| samples.push(s));
        (samples, d.counters())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value() {
        // The catalogue check value of CRC-16/CCITT-FALSE.
        assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
    }

    #[test]
    fn sliced_crc_matches_bitwise() {
        fn bitwise(data: &[u8]) -> u16 {
            let mut crc = 0xFFFFu16;
            for &b in data {
                crc ^= u16::from(b) << 8;
                for _ in 0..8 {
                    crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x1021 } else { crc << 1 };
                }
            }
            crc
        }
        let data: Vec<u8> = (0..300u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        for len in 0..data.len() {
            assert_eq!(crc16_ccitt_false(&data[..len]), bitwise(&data[..len]), "len {len}");
        }
    }
}
