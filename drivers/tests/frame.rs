//! ICD section 1 codec: table-driven edge cases and properties.

use proptest::prelude::*;
use station_drivers::imu::frame::{crc16_ccitt_false, encode_frame, encode_sample, DecodeCounters, FrameDecoder};
use station_drivers::imu::{status, Sample};

fn sample(seq: u16) -> Sample {
    Sample {
        seq,
        t_us: 1_000_000u32.wrapping_add(u32::from(seq) * 500),
        gyro_counts: [i32::from(seq) * 3 - 7, -1200, 4567],
        accel_counts: [12, -34_000, 980_000],
        temp_centi_c: 2512,
        status: status::NOMINAL,
    }
}

fn frames(seqs: impl IntoIterator<Item = u16>) -> Vec<u8> {
    seqs.into_iter().flat_map(|q| encode_sample(&sample(q))).collect()
}

fn decode_whole(bytes: &[u8]) -> (Vec<Sample>, DecodeCounters) {
    FrameDecoder::decode_all(bytes)
}

fn decode_chunked(bytes: &[u8], cuts: &[usize]) -> (Vec<Sample>, DecodeCounters) {
    let mut d = FrameDecoder::new();
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let c = c.clamp(at, bytes.len());
        d.push(&bytes[at..c], &mut |s| out.push(s));
        at = c;
    }
    d.push(&bytes[at..], &mut |s| out.push(s));
    d.finish(&mut |s| out.push(s));
    (out, d.counters())
}

fn counters(frames: u64, crc: u64, len: u64, lost: u64, resyncs: u64, skipped: u64) -> DecodeCounters {
    DecodeCounters {
        frames,
        crc_errors: crc,
        len_errors: len,
        lost_samples: lost,
        resyncs,
        bytes_skipped: skipped,
        other_frames: 0,
    }
}

/// A frame whose `len` byte is wrong (its CRC recomputed, so only `len` is at fault).
fn wrong_len_frame(seq: u16, len: u8) -> Vec<u8> {
    let mut f = encode_sample(&sample(seq)).to_vec();
    f[3] = len;
    let crc = crc16_ccitt_false(&f[2..38]);
    f[38..40].copy_from_slice(&crc.to_le_bytes());
    f
}

struct Case {
    name: &'static str,
    bytes: Vec<u8>,
    seqs: Vec<u16>,
    want: DecodeCounters,
}

fn cases() -> Vec<Case> {
    let mut v = Vec::new();
    v.push(Case { name: "clean", bytes: frames(0..3), seqs: vec![0, 1, 2], want: counters(3, 0, 0, 0, 0, 0) });

    let mut b = vec![0x00, 0x13, 0x55, 0x42, 0xFF];
    b.extend(frames(7..9));
    v.push(Case { name: "leading garbage", bytes: b, seqs: vec![7, 8], want: counters(2, 0, 0, 0, 1, 5) });

    let mut b = vec![0xAA, 0xAA, 0x01];
    b.extend(frames(7..9));
    v.push(Case {
        name: "leading garbage with lone sync bytes",
        bytes: b,
        seqs: vec![7, 8],
        want: counters(2, 0, 0, 0, 1, 3),
    });

    let mut bad = encode_sample(&sample(1));
    bad[20] ^= 0x01;
    let mut b = frames([0]);
    b.extend(bad);
    b.extend(frames([2]));
    v.push(Case { name: "bad crc", bytes: b, seqs: vec![0, 2], want: counters(2, 1, 0, 1, 1, 40) });

    let mut bad = encode_sample(&sample(1));
    bad[39] ^= 0x80;
    let mut b = frames([0]);
    b.extend(bad);
    b.extend(frames([2]));
    v.push(Case { name: "bad crc byte itself", bytes: b, seqs: vec![0, 2], want: counters(2, 1, 0, 1, 1, 40) });

    // A good frame whose payload holds a sync, type and len: in lock it is one frame.
    let mut s = sample(5);
    s.gyro_counts[0] = i32::from_le_bytes([0xAA, 0x55, 0x01, 0x22]);
    let tricky = encode_sample(&s);
    let mut b = tricky.to_vec();
    b.extend(frames([6]));
    v.push(Case {
        name: "sync inside a payload, in lock",
        bytes: b,
        seqs: vec![5, 6],
        want: counters(2, 0, 0, 0, 0, 0),
    });

    // Starting inside that frame: the payload's false sync fails its CRC.
    let mut b = tricky[10..].to_vec();
    b.extend(frames([6, 7]));
    v.push(Case { name: "false sync inside a payload", bytes: b, seqs: vec![6, 7], want: counters(2, 1, 0, 0, 1, 30) });

    // A frame cut short, then a good one that starts inside its 40-byte window.
    let mut b = frames([0]);
    b.extend_from_slice(&encode_sample(&sample(1))[..20]);
    b.extend(frames([2, 3]));
    v.push(Case {
        name: "good frame inside a bad frame's window",
        bytes: b,
        seqs: vec![0, 2, 3],
        want: counters(3, 1, 0, 1, 1, 20),
    });

    let mut b = frames([0]);
    b.extend(wrong_len_frame(1, 33));
    b.extend(frames([2]));
    v.push(Case { name: "wrong len (33)", bytes: b, seqs: vec![0, 2], want: counters(2, 0, 1, 1, 1, 40) });

    let mut b = frames([0]);
    b.extend(wrong_len_frame(1, 0xFF));
    b.extend(frames([2]));
    v.push(Case { name: "wrong len (255)", bytes: b, seqs: vec![0, 2], want: counters(2, 0, 1, 1, 1, 40) });

    let mut b = frames([0]);
    encode_frame(0x02, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10], &mut b).unwrap();
    encode_frame(0x7F, &[], &mut b).unwrap();
    b.extend(frames([1]));
    let mut want = counters(2, 0, 0, 0, 0, 0);
    want.other_frames = 2;
    v.push(Case { name: "unknown types skipped by len", bytes: b, seqs: vec![0, 1], want });

    // A long unknown frame that holds a whole type-1 frame: skipped as one.
    let mut b = frames([0]);
    encode_frame(0x10, &frames([99]), &mut b).unwrap();
    b.extend(frames([1]));
    let mut want = counters(2, 0, 0, 0, 0, 0);
    want.other_frames = 1;
    v.push(Case { name: "unknown type wrapping a sample frame", bytes: b, seqs: vec![0, 1], want });

    let mut b = frames([0]);
    let mut other = Vec::new();
    encode_frame(0x02, &[0x11; 12], &mut other).unwrap();
    other[8] ^= 0x04;
    b.extend(&other);
    b.extend(frames([1]));
    v.push(Case { name: "unknown type with bad crc", bytes: b, seqs: vec![0, 1], want: counters(2, 1, 0, 0, 1, 18) });

    v.push(Case {
        name: "seq wrap",
        bytes: frames([65534, 65535, 0, 1]),
        seqs: vec![65534, 65535, 0, 1],
        want: counters(4, 0, 0, 0, 0, 0),
    });

    v.push(Case {
        name: "seq gaps",
        bytes: frames([10, 13, 14, 20]),
        seqs: vec![10, 13, 14, 20],
        want: counters(4, 0, 0, 7, 0, 0),
    });

    v.push(Case {
        name: "seq gap across the wrap",
        bytes: frames([65533, 2]),
        seqs: vec![65533, 2],
        want: counters(2, 0, 0, 4, 0, 0),
    });

    // A repeated seq is a forward gap of 65535 by the ICD's definition.
    v.push(Case {
        name: "repeated seq",
        bytes: frames([4, 4]),
        seqs: vec![4, 4],
        want: counters(2, 0, 0, 65535, 0, 0),
    });

    let mut b = frames([0, 1]);
    b.extend_from_slice(&encode_sample(&sample(2))[..25]);
    v.push(Case { name: "cut off at the end", bytes: b, seqs: vec![0, 1], want: counters(2, 0, 0, 0, 0, 25) });

    let mut b = frames([0]);
    b.extend_from_slice(&[0xAA, 0x55, 0x01]);
    v.push(Case { name: "header cut off at the end", bytes: b, seqs: vec![0], want: counters(1, 0, 0, 0, 0, 3) });

    v.push(Case { name: "empty", bytes: vec![], seqs: vec![], want: counters(0, 0, 0, 0, 0, 0) });

    v.push(Case {
        name: "only garbage",
        bytes: (0..=255u8).collect(),
        seqs: vec![],
        want: counters(0, 0, 0, 0, 0, 256),
    });
    v
}

#[test]
fn table_of_cases_whole_and_byte_by_byte() {
    for c in cases() {
        let (got, counters) = decode_whole(&c.bytes);
        let seqs: Vec<u16> = got.iter().map(|s| s.seq).collect();
        assert_eq!(seqs, c.seqs, "{}: samples", c.name);
        assert_eq!(counters, c.want, "{}: counters", c.name);
        for s in &got {
            // Payload fields come back exactly (the tricky case has its own gyro x).
            let mut want = sample(s.seq);
            if c.name.starts_with("sync inside") && s.seq == 5 {
                want.gyro_counts[0] = s.gyro_counts[0];
            }
            assert_eq!(*s, want, "{}: sample fields", c.name);
        }
        let cuts: Vec<usize> = (1..c.bytes.len()).collect();
        let (got1, counters1) = decode_chunked(&c.bytes, &cuts);
        assert_eq!(got1, got, "{}: byte by byte samples", c.name);
        assert_eq!(counters1, counters, "{}: byte by byte counters", c.name);
    }
}

#[test]
fn frame_cut_in_half_across_reads() {
    let f = encode_sample(&sample(42));
    let mut d = FrameDecoder::new();
    let mut out = Vec::new();
    d.push(&f[..20], &mut |s| out.push(s));
    assert!(out.is_empty(), "half a frame yields nothing");
    assert_eq!(d.pending_bytes(), 20);
    assert_eq!(d.counters(), DecodeCounters::default(), "nothing decided yet");
    d.push(&f[20..], &mut |s| out.push(s));
    assert_eq!(out, vec![sample(42)]);
    assert_eq!(d.counters(), counters(1, 0, 0, 0, 0, 0));
    assert_eq!(d.pending_bytes(), 0);
}

#[test]
fn encoding_roundtrips_extreme_values() {
    let s = Sample {
        seq: 0xFFFF,
        t_us: u32::MAX,
        gyro_counts: [i32::MIN, i32::MAX, -1],
        accel_counts: [0, i32::MIN, i32::MAX],
        temp_centi_c: i16::MIN,
        status: 0xFFFF,
    };
    let f = encode_sample(&s);
    assert_eq!(&f[..4], &[0xAA, 0x55, 0x01, 34]);
    assert_eq!(crc16_ccitt_false(&f[2..38]).to_le_bytes(), [f[38], f[39]]);
    let (got, c) = decode_whole(&f);
    assert_eq!(got, vec![s]);
    assert_eq!(c.frames, 1);
}

#[test]
fn encode_frame_refuses_long_payload() {
    let mut out = Vec::new();
    assert!(encode_frame(2, &[0; 256], &mut out).is_err());
    assert!(out.is_empty());
    encode_frame(2, &[0; 255], &mut out).unwrap();
    assert_eq!(out.len(), 4 + 255 + 2);
}

// ---------------------------------------------------------------------------
// Properties, against a plain reference reading of ICD section 1.

/// The ICD rules written as plainly as possible, whole buffer at once.
fn reference(bytes: &[u8]) -> (Vec<Sample>, DecodeCounters, u64) {
    fn crc(data: &[u8]) -> u16 {
        let mut crc = 0xFFFFu16;
        for &b in data {
            crc ^= u16::from(b) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x1021 } else { crc << 1 };
            }
        }
        crc
    }
    let mut c = DecodeCounters::default();
    let mut out = Vec::new();
    let mut other_bytes = 0u64;
    let mut skipped_pending = false;
    let mut last: Option<u16> = None;
    let mut pos = 0;
    while pos < bytes.len() {
        let fail = |c: &mut DecodeCounters, skipped: &mut bool| {
            c.bytes_skipped += 1;
            *skipped = true;
        };
        if bytes.len() - pos < 4 || bytes[pos] != 0xAA || bytes[pos + 1] != 0x55 {
            fail(&mut c, &mut skipped_pending);
            pos += 1;
            continue;
        }
        let (ty, len) = (bytes[pos + 2], bytes[pos + 3] as usize);
        if ty == 1 && len != 34 {
            c.len_errors += 1;
            fail(&mut c, &mut skipped_pending);
            pos += 1;
            continue;
        }
        let total = 4 + len + 2;
        if bytes.len() - pos < total {
            fail(&mut c, &mut skipped_pending);
            pos += 1;
            continue;
        }
        let f = &bytes[pos..pos + total];
        if crc(&f[2..4 + len]) != u16::from_le_bytes([f[4 + len], f[5 + len]]) {
            c.crc_errors += 1;
            fail(&mut c, &mut skipped_pending);
            pos += 1;
            continue;
        }
        if skipped_pending {
            c.resyncs += 1;
            skipped_pending = false;
        }
        if ty == 1 {
            let g = |i: usize| i32::from_le_bytes(f[i..i + 4].try_into().unwrap());
            let s = Sample {
                seq: u16::from_le_bytes([f[4], f[5]]),
                t_us: u32::from_le_bytes(f[6..10].try_into().unwrap()),
                gyro_counts: [g(10), g(14), g(18)],
                accel_counts: [g(22), g(26), g(30)],
                temp_centi_c: i16::from_le_bytes([f[34], f[35]]),
                status: u16::from_le_bytes([f[36], f[37]]),
            };
            if let Some(p) = last {
                c.lost_samples += u64::from(s.seq.wrapping_sub(p).wrapping_sub(1));
            }
            last = Some(s.seq);
            c.frames += 1;
            out.push(s);
        } else {
            c.other_frames += 1;
            other_bytes += total as u64;
        }
        pos += total;
    }
    (out, c, other_bytes)
}

#[derive(Debug, Clone)]
enum Seg {
    Good(u16),
    Corrupt(u16, usize, u8),
    Truncated(u16, usize),
    WrongLen(u16, u8),
    Other(u8, Vec<u8>),
    Garbage(Vec<u8>),
}

fn seg() -> impl Strategy<Value = Seg> {
    prop_oneof![
        8 => any::<u16>().prop_map(Seg::Good),
        1 => (any::<u16>(), 2usize..40, 1u8..=255).prop_map(|(q, i, x)| Seg::Corrupt(q, i, x)),
        1 => (any::<u16>(), 1usize..40).prop_map(|(q, n)| Seg::Truncated(q, n)),
        1 => (any::<u16>(), any::<u8>()).prop_map(|(q, l)| Seg::WrongLen(q, l)),
        1 => (2u8..=255, proptest::collection::vec(any::<u8>(), 0..80)).prop_map(|(t, p)| Seg::Other(t, p)),
        // Garbage rich in sync bytes, to stress false syncs.
        1 => proptest::collection::vec(prop_oneof![Just(0xAAu8), Just(0x55u8), Just(0x01u8), Just(34u8), any::<u8>()], 0..60)
            .prop_map(Seg::Garbage),
    ]
}

fn build(segs: &[Seg], seq_base: u16) -> Vec<u8> {
    let mut b = Vec::new();
    for s in segs {
        match s {
            // Mostly consecutive seqs, so the gap counting is exercised on real runs.
            Seg::Good(q) => {
                let q = if q % 4 == 0 { *q } else { seq_base.wrapping_add((b.len() / 40) as u16) };
                b.extend(encode_sample(&sample(q)));
            }
            Seg::Corrupt(q, i, x) => {
                let mut f = encode_sample(&sample(*q));
                f[*i] ^= x;
                b.extend(f);
            }
            Seg::Truncated(q, n) => b.extend_from_slice(&encode_sample(&sample(*q))[..*n]),
            Seg::WrongLen(q, l) => b.extend(wrong_len_frame(*q, *l)),
            Seg::Other(t, p) => encode_frame(*t, p, &mut b).unwrap(),
            Seg::Garbage(g) => b.extend(g),
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_chunking_changes_nothing(
        segs in proptest::collection::vec(seg(), 0..60),
        base in any::<u16>(),
        mut cuts in proptest::collection::vec(0usize..4000, 0..40),
    ) {
        let bytes = build(&segs, base);
        cuts.sort_unstable();
        let whole = decode_whole(&bytes);
        let chunked = decode_chunked(&bytes, &cuts);
        prop_assert_eq!(&chunked, &whole);
        let (ref_samples, ref_counters, other_bytes) = reference(&bytes);
        prop_assert_eq!(&whole.0, &ref_samples);
        prop_assert_eq!(whole.1, ref_counters);
        // Every byte is in a good frame or skipped.
        prop_assert_eq!(whole.1.frames * 40 + other_bytes + whole.1.bytes_skipped, bytes.len() as u64);
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_match_reference(
        bytes in proptest::collection::vec(any::<u8>(), 0..3000),
        mut cuts in proptest::collection::vec(0usize..3000, 0..20),
    ) {
        cuts.sort_unstable();
        let whole = decode_whole(&bytes);
        prop_assert_eq!(&decode_chunked(&bytes, &cuts), &whole);
        let (ref_samples, ref_counters, _) = reference(&bytes);
        prop_assert_eq!(&whole.0, &ref_samples);
        prop_assert_eq!(whole.1, ref_counters);
    }

    #[test]
    fn every_good_frame_survives_garbage_between(
        garbage in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..50), 1..30),
    ) {
        // Garbage between good frames may cost false syncs, never a good frame:
        // after a failed check the decoder resumes one byte after the sync.
        let mut bytes = Vec::new();
        for (i, g) in garbage.iter().enumerate() {
            bytes.extend(g);
            bytes.extend(encode_sample(&sample(i as u16)));
        }
        let (got, _) = decode_whole(&bytes);
        let seqs: Vec<u16> = got.iter().map(|s| s.seq).collect();
        // A garbage run can itself hold a valid frame only by a 2^-16 CRC accident;
        // the good frames must all be there, in order.
        let want: Vec<u16> = (0..garbage.len() as u16).collect();
        let mut it = seqs.iter();
        for w in &want {
            prop_assert!(it.any(|s| s == w), "seq {} missing from {:?}", w, seqs);
        }
    }
}
