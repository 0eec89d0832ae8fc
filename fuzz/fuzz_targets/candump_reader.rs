//! The candump log reader (`CandumpReader`, what `station decode --can` and
//! `station replay --can` stream a log through) on arbitrary bytes from
//! memory: never panics, always ends, and gives the same frames and counts
//! whatever the read chunking (sizes and `Interrupted` reads taken from the
//! data), matching a plain line-by-line reading with the 512-byte line limit.
//! An I/O error ends the log with an error, and the reader stays ended.
#![no_main]

use std::io::{self, BufRead, Cursor, Read};

use libfuzzer_sys::fuzz_target;
use station_drivers::imu::can_frame::{CanAssembler, RxFrame};
use station_drivers::imu::capture::{parse_candump_line, CandumpLine, CandumpReader, CandumpStats, CaptureError};

/// A `BufRead` over `data` that hands out chunks of 1..=67 bytes, sizes
/// from `plan`, interrupting some reads and failing at `fail_at` if set.
struct Chunky<'a> {
    data: &'a [u8],
    pos: usize,
    plan: &'a [u8],
    step: usize,
    chunk: usize,
    fail_at: Option<usize>,
}

impl<'a> Chunky<'a> {
    fn new(data: &'a [u8], plan: &'a [u8], fail_at: Option<usize>) -> Self {
        Self { data, pos: 0, plan, step: 0, chunk: 0, fail_at }
    }
}

impl Read for Chunky<'_> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let n = {
            let avail = self.fill_buf()?;
            let n = avail.len().min(out.len());
            out[..n].copy_from_slice(&avail[..n]);
            n
        };
        self.consume(n);
        Ok(n)
    }
}

impl BufRead for Chunky<'_> {
    fn fill_buf(&mut self) -> io::Result<&[u8]> {
        if self.fail_at.is_some_and(|f| self.pos >= f) {
            return Err(io::Error::other("fuzz: read failed"));
        }
        if self.chunk == 0 {
            let p = if self.plan.is_empty() { 0 } else { self.plan[self.step % self.plan.len()] };
            self.step += 1;
            if p % 11 == 0 && self.step % 3 == 0 {
                return Err(io::ErrorKind::Interrupted.into());
            }
            self.chunk = usize::from(p) % 67 + 1;
        }
        let end = (self.pos + self.chunk).min(self.data.len());
        let end = self.fail_at.map_or(end, |f| end.min(f));
        Ok(&self.data[self.pos..end])
    }

    fn consume(&mut self, n: usize) {
        self.pos += n;
        self.chunk = self.chunk.saturating_sub(n);
    }
}

/// All frames and the stats; the error, if the reader gave one.
fn read_all<R: BufRead>(mut r: CandumpReader<R>) -> (Vec<RxFrame>, CandumpStats, Option<CaptureError>) {
    let mut frames = Vec::new();
    let mut err = None;
    loop {
        match r.next_frame() {
            Ok(Some(f)) => {
                assert!(f.len <= 8);
                frames.push(f);
            }
            Ok(None) => break,
            Err(e) => {
                assert!(!e.to_string().is_empty());
                err = Some(e);
                break;
            }
        }
    }
    // Ended for good.
    assert!(matches!(r.next_frame(), Ok(None)));
    (frames, r.stats().clone(), err)
}

/// The reference: split on '\n'; a line of more than 512 bytes (its newline
/// included) is bad, so is one that is not UTF-8; blank lines count as lines
/// and nothing else.
fn reference(data: &[u8]) -> (Vec<RxFrame>, CandumpStats) {
    let mut frames = Vec::new();
    let mut st = CandumpStats::default();
    for line in data.split_inclusive(|&b| b == b'\n') {
        st.lines += 1;
        let parsed = match std::str::from_utf8(line) {
            _ if line.len() > 512 => CandumpLine::Bad("longer than any candump line (512 bytes)"),
            Ok(s) if s.trim().is_empty() => continue,
            Ok(s) => parse_candump_line(s),
            Err(_) => CandumpLine::Bad("not UTF-8 text"),
        };
        match parsed {
            CandumpLine::Frame(f) => {
                st.frames += 1;
                frames.push(f);
            }
            CandumpLine::Ignored => st.ignored_lines += 1,
            CandumpLine::Bad(why) => {
                st.bad_lines += 1;
                if st.first_bad.len() < 20 {
                    st.first_bad.push((st.lines, why));
                }
            }
        }
    }
    (frames, st)
}

fuzz_target!(|input: &[u8]| {
    // The first bytes steer the chunking; the rest is the log.
    let (plan, data) = input.split_at(input.len().min(4));

    let (frames, stats, err) = read_all(CandumpReader::new("fuzz.log", Cursor::new(data)));
    assert!(err.is_none(), "{err:?}");
    let (ref_frames, ref_stats) = reference(data);
    assert_eq!(frames, ref_frames);
    assert_eq!(stats, ref_stats);
    assert_eq!(stats.frames, frames.len() as u64);
    assert!(stats.frames + stats.ignored_lines + stats.bad_lines <= stats.lines);
    assert!(stats.lines <= data.len() as u64);

    let (f2, s2, e2) = read_all(CandumpReader::new("fuzz.log", Chunky::new(data, plan, None)));
    assert!(e2.is_none(), "{e2:?}");
    assert_eq!((&f2, &s2), (&frames, &stats));

    // A read error part way: an error, never a panic or a hang; the frames
    // before it are a prefix of the whole log's.
    if let Some(&p) = plan.first() {
        if !data.is_empty() {
            let fail_at = usize::from(p) * data.len() / 256;
            let (f3, _, e3) = read_all(CandumpReader::new("fuzz.log", Chunky::new(data, plan, Some(fail_at))));
            assert!(e3.is_some());
            assert!(f3.len() <= frames.len() && f3[..] == frames[..f3.len()]);
        }
    }

    // And on into the assembler, as replay does.
    let mut a = CanAssembler::new(0x180, 500.0);
    let mut n = 0u64;
    for f in &frames {
        a.push(f, &mut |_| n += 1);
    }
    a.finish(&mut |_| n += 1);
    assert_eq!(a.counters().frames, n);
});
