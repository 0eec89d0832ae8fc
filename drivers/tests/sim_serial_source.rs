//! The mock serial device read through the station's real serial source
//! (tokio-serial on the pty): every frame seen, injected faults counted as
//! injected, a vanished device reconnected.
#![allow(clippy::field_reassign_with_default)]

use std::path::PathBuf;
use std::time::Duration;

use station_drivers::imu::serial::{FirstOpen, SerialSource, SourceBuilder, SourceEvent, SourceStats};
use station_drivers::imu::Sample;
use station_drivers::sim::{ImuNominal, ServeConfig, SimConfig, SimServer, Site, TableGeometry};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

fn serve_cfg(sim: SimConfig, duration_s: Option<f64>, link: Option<PathBuf>) -> ServeConfig {
    ServeConfig {
        sim,
        site: Site::new(28.22, 50.0, None),
        nominal: ImuNominal::default(),
        geometry: TableGeometry::default(),
        operator: false,
        table_address: None,
        table_pty: false,
        imu_link: link,
        duration_s,
    }
}

struct Source {
    samples: mpsc::Receiver<Sample>,
    events: mpsc::Receiver<SourceEvent>,
    cancel: CancellationToken,
    task: tokio::task::JoinHandle<Result<SourceStats, station_drivers::imu::serial::SerialError>>,
}

fn start_source(device: PathBuf) -> Source {
    let (stx, samples) = mpsc::channel(1 << 16);
    let (etx, events) = mpsc::channel(1024);
    let cancel = CancellationToken::new();
    let src = SerialSource::new(device, 921_600)
        .with_backoff(Duration::from_millis(20), Duration::from_millis(200))
        .with_stats_interval(Duration::from_millis(100))
        .with_first_open(FirstOpen::Retry);
    let task = tokio::spawn(src.run(stx, etx, cancel.clone()));
    Source { samples, events, cancel, task }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_source_sees_every_frame_and_the_injected_faults() {
    let mut sim = SimConfig::default();
    sim.speedup = 10.0;
    sim.faults.drop_probability = 0.002;
    sim.faults.corrupt_probability = 0.003;
    sim.faults.garbage_bursts_per_min = 120.0;
    sim.faults.garbage_burst_bytes = 40;
    let server = SimServer::start(serve_cfg(sim, Some(4.0), None)).unwrap();
    let mut src = start_source(server.imu_path());
    let mut got = Vec::new();
    // Until production has ended and the reader has drained.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        match tokio::time::timeout(Duration::from_millis(700), src.samples.recv()).await {
            Ok(Some(s)) => got.push(s),
            Ok(None) => break,
            Err(_) if server.stats().imu_time_us >= 4_000_000 => break,
            Err(_) => {}
        }
        assert!(tokio::time::Instant::now() < deadline, "timed out with {} samples", got.len());
    }
    src.cancel.cancel();
    let stats = src.task.await.unwrap().unwrap();
    let served = server.stats();
    server.shutdown();
    let (c, inj) = (stats.decode, served.injected);
    assert!(inj.dropped_samples > 0 && inj.corrupted_frames > 0 && inj.garbage_bursts > 0, "{inj:?}");
    assert_eq!(served.sent_samples + served.unread_samples + inj.dropped_samples, 8000);
    assert_eq!(c.frames, served.sent_samples - inj.corrupted_frames, "{c:?} {inj:?}");
    assert_eq!(got.len() as u64, c.frames);
    assert_eq!(c.crc_errors, inj.corrupted_frames);
    assert!(c.bytes_skipped >= inj.garbage_bytes);
    // Every seq 0..8000 not received was dropped, corrupted, or produced before
    // the source had the device open (unread): inside the received span it is a
    // counted loss, outside it an edge.
    let edge = u64::from(got[0].seq) + (7999 - u64::from(got.last().unwrap().seq));
    assert_eq!(c.lost_samples + edge, inj.dropped_samples + inj.corrupted_frames + served.unread_samples);
    assert_eq!(stats.reconnects, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_source_reconnects_when_the_mock_device_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyIMU");
    let mut sim = SimConfig::default();
    sim.speedup = 10.0;
    sim.faults.vanish_at_s = Some(1.0);
    sim.faults.vanish_for_s = 0.5;
    let server = SimServer::start(serve_cfg(sim, None, Some(link.clone()))).unwrap();
    let mut src = start_source(link);
    let mut got = Vec::new();
    let mut reconnected = false;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    while !(reconnected && got.len() > 8000) {
        tokio::select! {
            Some(s) = src.samples.recv() => got.push(s),
            Some(e) = src.events.recv() => reconnected |= matches!(e, SourceEvent::Reconnected { .. }),
        }
        assert!(tokio::time::Instant::now() < deadline, "timed out: {} samples, reconnected {reconnected}", got.len());
    }
    src.cancel.cancel();
    let stats = src.task.await.unwrap().unwrap();
    let served = server.stats();
    server.shutdown();
    assert_eq!(stats.reconnects, 1);
    assert!(served.lost_while_gone > 0);
    // Exactly one seq gap, covering at least what was produced while gone.
    let gaps: Vec<u64> =
        got.windows(2).map(|w| u64::from(w[1].seq.wrapping_sub(w[0].seq)) - 1).filter(|&g| g > 0).collect();
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert!(gaps[0] >= served.lost_while_gone, "{gaps:?} vs {}", served.lost_while_gone);
    assert_eq!(stats.decode.crc_errors, 0);
}
