//! CAN sample assembly (ICD section 2): order, missing frames, gaps, wraps, time.

use proptest::prelude::*;
use station_drivers::imu::can::{
    carries_time, encode_can_sample, CanAssembler, CanCounters, CanError, CanSource, CandumpTransport,
    ChannelTransport, MemoryTransport, RxFrame,
};
use station_drivers::imu::capture::{CaptureInterface, CaptureMeta, CaptureWriter, UnitInfo};
use station_drivers::imu::serial::{FirstOpen, SourceBuilder, SourceEvent};
use station_drivers::imu::{status, Sample};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

const BASE: u16 = 0x180;
const DT_US: i64 = 2000; // 500 Hz
const RX0: i64 = 1_700_000_000_000_000;

/// Sample `k` of a run: receive time and IMU clock on one timeline (the IMU
/// clock is the receive clock mod 2^32), so every time is checkable exactly.
fn sample(k: u64, seq0: u16) -> Sample {
    let rx = RX0 + k as i64 * DT_US;
    Sample {
        seq: seq0.wrapping_add(k as u16),
        t_us: rx.rem_euclid(1 << 32) as u32,
        gyro_counts: [k as i32 * 7 - 5000, -(k as i32), 8_388_607],
        accel_counts: [-8_388_608, 1, (k % 977) as i32],
        temp_centi_c: 3150,
        status: status::NOMINAL | ((k as u16 & 1) << 8),
    }
}

fn rx_time(k: u64) -> i64 {
    RX0 + k as i64 * DT_US
}

/// Frames of sample `k`, per sample a list (base+3 when `seq0 + k` is a time sample).
fn sample_frames(k: u64, seq0: u16) -> Vec<RxFrame> {
    let s = sample(k, seq0);
    let with_time = carries_time(u64::from(seq0) + k);
    encode_can_sample(&s, BASE, with_time).unwrap().rx(rx_time(k)).collect()
}

fn assemble(frames: &[RxFrame]) -> (Vec<Sample>, CanCounters) {
    let mut a = CanAssembler::new(BASE, 500.0);
    let mut out = Vec::new();
    for f in frames {
        a.push(f, &mut |s| out.push(s));
    }
    a.finish(&mut |s| out.push(s));
    (out, a.counters())
}

/// The assembler's seq is the 8-bit seq unwrapped: equal to the unit's u16
/// seq up to a constant multiple of 256.
fn assert_same(got: &[Sample], want: &[Sample]) {
    assert_eq!(got.len(), want.len(), "sample count");
    let Some(first) = got.first() else { return };
    let offset = want[0].seq.wrapping_sub(first.seq);
    assert_eq!(offset % 256, 0, "seq offset {offset} is a whole number of 8-bit wraps");
    for (g, w) in got.iter().zip(want) {
        let mut g = *g;
        g.seq = g.seq.wrapping_add(offset);
        assert_eq!(g, *w);
    }
}

#[test]
fn clean_run_roundtrips_every_field_and_wraps_seq() {
    // 1000 samples: seq wraps the 8-bit counter almost four times.
    let frames: Vec<RxFrame> = (0..1000).flat_map(|k| sample_frames(k, 0)).collect();
    let (got, c) = assemble(&frames);
    let want: Vec<Sample> = (0..1000).map(|k| sample(k, 0)).collect();
    assert_same(&got, &want);
    assert_eq!(c.frames, 1000);
    assert_eq!((c.incomplete_samples, c.lost_samples, c.ignored_frames, c.duplicate_frames), (0, 0, 0, 0));
    assert_eq!(c.time_frames, 10);
}

#[test]
fn samples_before_the_first_time_frame_get_back_filled_times() {
    // Starting at seq 37: the first base+3 comes with seq 100.
    let frames: Vec<RxFrame> = (0..300).flat_map(|k| sample_frames(k, 37)).collect();
    let (got, c) = assemble(&frames);
    assert_same(&got, &(0..300).map(|k| sample(k, 37)).collect::<Vec<_>>());
    assert_eq!(c.frames, 300);
}

#[test]
fn out_of_order_frames_within_a_sample_are_fine() {
    let mut frames = Vec::new();
    for k in 0..400u64 {
        let mut f = sample_frames(k, 0);
        // Every order of the frames of a sample, the time frame included.
        let n = f.len();
        f.rotate_left((k as usize) % n);
        if k % 2 == 1 {
            f.reverse();
        }
        frames.extend(f);
    }
    let (got, c) = assemble(&frames);
    assert_same(&got, &(0..400).map(|k| sample(k, 0)).collect::<Vec<_>>());
    assert_eq!((c.frames, c.incomplete_samples, c.lost_samples), (400, 0, 0));
}

#[test]
fn a_missing_frame_drops_and_counts_the_sample() {
    let mut frames = Vec::new();
    let mut want = Vec::new();
    for k in 0..500u64 {
        let f = sample_frames(k, 0);
        match k {
            // One data frame missing: incomplete (never half-used).
            17 => frames.extend(f.iter().filter(|x| x.id != u32::from(BASE) + 1)),
            250 => frames.extend(f.iter().filter(|x| x.id != u32::from(BASE))),
            // All frames missing: a seq gap.
            300 | 301 => {}
            _ => {
                frames.extend(f);
                want.push(sample(k, 0));
            }
        }
    }
    let (got, c) = assemble(&frames);
    assert_same(&got, &want);
    assert_eq!(c.incomplete_samples, 2);
    assert_eq!(c.lost_samples, 4, "2 incomplete + 2 missing");
    assert_eq!(c.frames, 496);
}

#[test]
fn a_lost_time_frame_costs_nothing() {
    // base+3 of seq 200 and 300 missing: the clock is extrapolated.
    let mut frames = Vec::new();
    for k in 0..600u64 {
        frames.extend(
            sample_frames(k, 0).into_iter().filter(|f| !(f.id == u32::from(BASE) + 3 && (k == 200 || k == 300))),
        );
    }
    let (got, _) = assemble(&frames);
    assert_same(&got, &(0..600).map(|k| sample(k, 0)).collect::<Vec<_>>());
}

#[test]
fn gaps_of_256_and_more_are_told_from_wraps_by_receive_time() {
    for gap in [255u64, 256, 257, 300, 512, 1000] {
        let mut frames = Vec::new();
        let mut want = Vec::new();
        for k in 0..(600 + gap) {
            if (100..100 + gap).contains(&k) {
                continue;
            }
            frames.extend(sample_frames(k, 0));
            want.push(sample(k, 0));
        }
        let (got, c) = assemble(&frames);
        assert_same(&got, &want);
        assert_eq!(c.lost_samples, gap, "gap {gap}");
        assert_eq!(c.incomplete_samples, 0);
    }
}

#[test]
fn incomplete_samples_at_either_end_are_counted() {
    let mut frames: Vec<RxFrame> = sample_frames(0, 0).into_iter().skip(1).collect();
    for k in 1..300 {
        frames.extend(sample_frames(k, 0));
    }
    frames.extend(sample_frames(300, 0).into_iter().take(2));
    let (got, c) = assemble(&frames);
    assert_same(&got, &(1..300).map(|k| sample(k, 0)).collect::<Vec<_>>());
    assert_eq!((c.incomplete_samples, c.lost_samples), (2, 2));
}

#[test]
fn other_ids_and_repeats_are_ignored() {
    let mut frames = Vec::new();
    for k in 0..200u64 {
        let f = sample_frames(k, 0);
        frames.push(RxFrame::standard(rx_time(k), 0x100, [0xFF; 8]));
        frames.push(RxFrame { extended: true, ..f[0] });
        frames.extend(f.iter().copied());
        if k == 50 {
            frames.push(f[1]); // a repeat after completion
        }
    }
    let (got, c) = assemble(&frames);
    assert_same(&got, &(0..200).map(|k| sample(k, 0)).collect::<Vec<_>>());
    assert_eq!(c.ignored_frames, 400);
    assert_eq!(c.duplicate_frames, 1);
    assert_eq!((c.incomplete_samples, c.lost_samples), (0, 0));
}

#[test]
fn no_time_frames_at_all_falls_back_to_receive_time() {
    let frames: Vec<RxFrame> =
        (0..1000).flat_map(|k| sample_frames(k, 0)).filter(|f| f.id != u32::from(BASE) + 3).collect();
    let (got, c) = assemble(&frames);
    // Temperature is unknown without base+3; the clock comes from receive times.
    let want: Vec<Sample> = (0..1000).map(|k| Sample { temp_centi_c: 0, ..sample(k, 0) }).collect();
    assert_same(&got, &want);
    assert_eq!(c.time_frames, 0);
}

#[test]
fn encoder_refuses_counts_beyond_24_bits() {
    let mut s = sample(0, 0);
    s.gyro_counts[1] = 8_388_608;
    let e = encode_can_sample(&s, BASE, false).unwrap_err();
    assert!(e.to_string().contains("gyro y"), "{e}");
    s.gyro_counts[1] = 0;
    s.accel_counts[2] = -8_388_609;
    assert!(encode_can_sample(&s, BASE, false).is_err());
}

#[tokio::test]
async fn source_over_memory_and_candump_transports() {
    let frames: Vec<RxFrame> = (0..700).flat_map(|k| sample_frames(k, 0)).collect();
    let want: Vec<Sample> = (0..700).map(|k| sample(k, 0)).collect();

    // In memory, teeing candump lines into a capture file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.log");
    let meta = CaptureMeta::new(
        UnitInfo { model: "RLG-IMU".into(), serial_number: "SN1".into() },
        "digest",
        CaptureInterface::Can { interface: "can0".into(), id_base: BASE },
    );
    let writer = std::sync::Arc::new(std::sync::Mutex::new(CaptureWriter::create(&path, meta).unwrap()));
    let (tx, mut rx) = mpsc::channel(64);
    let collect = tokio::spawn(async move {
        let mut v = Vec::new();
        while let Some(s) = rx.recv().await {
            v.push(s);
        }
        v
    });
    let counters = CanSource::new("can0", BASE, 500.0)
        .with_raw_sink(Box::new(writer.clone()))
        .run_transport(MemoryTransport::new(frames.clone()), tx, CancellationToken::new())
        .await
        .unwrap()
        .can
        .unwrap();
    assert_same(&collect.await.unwrap(), &want);
    assert_eq!(counters.frames, 700);
    let writer = std::sync::Arc::try_unwrap(writer).unwrap().into_inner().unwrap();
    writer.finish().unwrap();

    // Replayed from the candump capture it just wrote.
    let (tx, mut rx) = mpsc::channel(64);
    let collect = tokio::spawn(async move {
        let mut v = Vec::new();
        while let Some(s) = rx.recv().await {
            v.push(s);
        }
        v
    });
    let transport = CandumpTransport::open(&path).unwrap();
    let counters2 = CanSource::new("can0", BASE, 500.0)
        .run_transport(transport, tx, CancellationToken::new())
        .await
        .unwrap()
        .can
        .unwrap();
    assert_same(&collect.await.unwrap(), &want);
    assert_eq!(counters2, counters);
}

/// A live source whose interface goes away (the transport ends, as when
/// an adapter is unplugged) and comes back: it reports the loss, reopens
/// with backoff after a failed attempt, and the outage is a counted `seq`
/// gap; every frame received is in the raw capture.
#[tokio::test]
async fn live_source_reopens_a_lost_interface_and_counts_the_gap() {
    // Connection 1: samples 0..400; connection 2: 450..900 (50 lost while gone).
    let (tx1, rx1) = mpsc::channel(4096);
    let (tx2, rx2) = mpsc::channel(4096);
    let mut opens: Vec<Result<ChannelTransport, CanError>> = vec![
        Ok(ChannelTransport(rx2)),
        Err(CanError::Open { interface: "can0".into(), message: "No such device".into() }),
        Ok(ChannelTransport(rx1)),
    ];
    let raw = std::sync::Arc::new(std::sync::Mutex::new(Vec::<u8>::new()));
    let (stx, mut srx) = mpsc::channel(64);
    let (etx, mut erx) = mpsc::channel(64);
    let cancel = CancellationToken::new();
    let source = CanSource::new("can0", BASE, 500.0)
        .with_raw_sink(Box::new(raw.clone()))
        .with_backoff(std::time::Duration::from_millis(5), std::time::Duration::from_millis(20))
        .with_first_open(FirstOpen::FailFast);
    let task = tokio::spawn(source.run_with(
        move || opens.pop().unwrap_or_else(|| Err(CanError::Open { interface: "can0".into(), message: "gone".into() })),
        stx,
        etx,
        cancel.clone(),
    ));
    let mut sent_frames = 0usize;
    for k in 0..400 {
        for f in sample_frames(k, 0) {
            tx1.send(f).await.unwrap();
            sent_frames += 1;
        }
    }
    drop(tx1); // the interface goes away
    for k in 450..900 {
        for f in sample_frames(k, 0) {
            tx2.send(f).await.unwrap();
            sent_frames += 1;
        }
    }
    let mut got = Vec::new();
    while got.len() < 850 {
        got.push(srx.recv().await.expect("samples"));
    }
    cancel.cancel();
    let stats = task.await.unwrap().unwrap();
    let want: Vec<Sample> = (0..400).chain(450..900).map(|k| sample(k, 0)).collect();
    assert_same(&got, &want);
    let c = stats.can.unwrap();
    assert_eq!((c.frames, c.lost_samples, c.incomplete_samples), (850, 50, 0));
    assert_eq!((stats.decode.frames, stats.decode.lost_samples), (850, 50));
    assert_eq!((stats.connects, stats.reconnects), (2, 1));
    let mut events = Vec::new();
    while let Ok(e) = erx.try_recv() {
        events.push(e);
    }
    let kinds: Vec<&str> = events
        .iter()
        .filter_map(|e| match e {
            SourceEvent::Connected { .. } => Some("connected"),
            SourceEvent::Lost { .. } => Some("lost"),
            SourceEvent::OpenFailed { .. } => Some("open failed"),
            SourceEvent::Reconnected { attempts: 1, .. } => Some("reconnected"),
            _ => None,
        })
        .collect();
    assert_eq!(kinds, ["connected", "lost", "open failed", "reconnected"], "{events:?}");
    let raw = raw.lock().unwrap();
    assert_eq!(raw.iter().filter(|&&b| b == b'\n').count(), sent_frames);
}

/// A misnamed interface is reported at once, not retried forever.
#[tokio::test]
async fn live_source_fails_fast_on_a_missing_interface() {
    let (stx, _srx) = mpsc::channel(4);
    let (etx, _erx) = mpsc::channel(4);
    let r = CanSource::new("can9", BASE, 500.0)
        .run_with(
            || Err::<MemoryTransport, _>(CanError::Open { interface: "can9".into(), message: "No such device".into() }),
            stx,
            etx,
            CancellationToken::new(),
        )
        .await;
    assert!(matches!(r, Err(CanError::Open { .. })), "{r:?}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Random frame loss and within-sample shuffles: exactly the complete
    /// samples come out, with their times, and the counters follow ICD section 2.
    #[test]
    fn random_loss_matches_the_definition(
        n in 1u64..700,
        seq0 in any::<u16>(),
        drop_p in 0.0f64..0.3,
        seed in any::<u64>(),
    ) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut frames = Vec::new();
        let mut parts_present = Vec::new();
        for k in 0..n {
            let mut f: Vec<RxFrame> = sample_frames(k, seq0).into_iter().filter(|_| !rng.random_bool(drop_p)).collect();
            let n_f = f.len().max(1);
            f.rotate_left(rng.random_range(0..n_f));
            parts_present.push(f.iter().filter(|x| x.id < u32::from(BASE) + 3).count());
            frames.extend(f);
        }
        let (got, c) = assemble(&frames);
        let complete: Vec<u64> = (0..n).filter(|&k| parts_present[k as usize] == 3).collect();
        let want: Vec<Sample> = complete.iter().map(|&k| sample(k, seq0)).collect();
        prop_assert_eq!(got.len(), want.len());
        // Seq and time are exact; temperature is whatever base+3 last said (constant here) or 0 before any.
        for (g, w) in got.iter().zip(&want) {
            prop_assert_eq!(g.seq.wrapping_sub(w.seq) % 256, got[0].seq.wrapping_sub(want[0].seq) % 256);
            prop_assert_eq!(g.t_us, w.t_us);
            prop_assert_eq!(g.gyro_counts, w.gyro_counts);
            prop_assert_eq!(g.accel_counts, w.accel_counts);
            prop_assert_eq!(g.status, w.status);
        }
        let incomplete = parts_present.iter().filter(|&&p| p > 0 && p < 3).count() as u64;
        prop_assert_eq!(c.incomplete_samples, incomplete);
        let lost = match (complete.first(), complete.last()) {
            (Some(&a), Some(&b)) => {
                let inside = (b - a + 1) - complete.len() as u64;
                let outside = (0..n).filter(|&k| (k < a || k > b) && parts_present[k as usize] > 0).count() as u64;
                inside + outside
            }
            _ => incomplete,
        };
        prop_assert_eq!(c.lost_samples, lost);
        prop_assert_eq!(c.frames, complete.len() as u64);
    }

    #[test]
    fn arbitrary_frames_never_panic(
        frames in proptest::collection::vec((any::<i64>(), 0x17Eu32..0x186, any::<bool>(), 0u8..=8, any::<[u8; 8]>()), 0..500),
    ) {
        let frames: Vec<RxFrame> = frames
            .into_iter()
            .map(|(t, id, extended, len, data)| RxFrame { rx_time_us: t / 4, id, extended, len, data })
            .collect();
        let (got, c) = assemble(&frames);
        prop_assert_eq!(c.frames, got.len() as u64);
        prop_assert_eq!(c.can_frames, frames.len() as u64);
    }
}
