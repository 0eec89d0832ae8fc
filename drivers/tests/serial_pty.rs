//! The serial source through real pty pairs (`SerialStream::pair()`).
//!
//! The source opens a device path, as it would `/dev/ttyUSB0`; here that path
//! is a symlink to the pty slave (like udev's `/dev/serial/by-id/...`), so a
//! test can "unplug" the adapter by closing the master and "plug in" a new
//! one by pointing the link at a fresh pair.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use station_drivers::imu::frame::encode_sample;
use station_drivers::imu::serial::{FirstOpen, SerialError, SerialSource, SourceBuilder, SourceEvent, SourceStats};
use station_drivers::imu::{status, Sample};
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_serial::{SerialPort, SerialStream};
use tokio_util::sync::CancellationToken;

const WAIT: Duration = Duration::from_secs(20);

fn sample(seq: u32) -> Sample {
    Sample {
        seq: seq as u16,
        t_us: seq.wrapping_mul(500),
        gyro_counts: [seq as i32, -(seq as i32), 0x55AA],
        accel_counts: [1, 2, 3],
        temp_centi_c: 2500,
        status: status::NOMINAL,
    }
}

fn frames(seqs: std::ops::Range<u32>) -> Vec<u8> {
    seqs.flat_map(|q| encode_sample(&sample(q))).collect()
}

/// A pty pair whose slave is reachable at `link`. The pair's own slave
/// handle is closed so the source can open the path exclusively.
fn plug(link: &Path) -> SerialStream {
    let (master, slave) = SerialStream::pair().expect("pty pair");
    let name = slave.name().expect("slave pty has a name");
    drop(slave);
    point(link, Path::new(&name));
    master
}

/// Atomically repoint the symlink.
fn point(link: &Path, target: &Path) {
    let tmp = link.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

struct Running {
    samples: mpsc::Receiver<Sample>,
    events: mpsc::Receiver<SourceEvent>,
    cancel: CancellationToken,
    task: JoinHandle<Result<SourceStats, SerialError>>,
    raw: Arc<Mutex<Vec<u8>>>,
}

fn start(device: &Path, first_open: FirstOpen) -> Running {
    let raw = Arc::new(Mutex::new(Vec::new()));
    let (stx, samples) = mpsc::channel(1024);
    let (etx, events) = mpsc::channel(1024);
    let cancel = CancellationToken::new();
    let source = SerialSource::new(device, 921_600)
        .with_raw_sink(Box::new(raw.clone()))
        .with_backoff(Duration::from_millis(20), Duration::from_millis(200))
        .with_stats_interval(Duration::from_millis(50))
        .with_first_open(first_open);
    let task = tokio::spawn(source.run(stx, etx, cancel.clone()));
    Running { samples, events, cancel, task, raw }
}

async fn take(rx: &mut mpsc::Receiver<Sample>, n: usize) -> Vec<Sample> {
    let mut got = Vec::with_capacity(n);
    tokio::time::timeout(WAIT, async {
        while got.len() < n {
            match rx.recv().await {
                Some(s) => got.push(s),
                None => break,
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out with {} of {n} samples", got.len()));
    got
}

/// Wait for the first event matching `want`, returning the ones before it too.
async fn until(rx: &mut mpsc::Receiver<SourceEvent>, want: impl Fn(&SourceEvent) -> bool) -> Vec<SourceEvent> {
    let mut seen = Vec::new();
    tokio::time::timeout(WAIT, async {
        loop {
            let e = rx.recv().await.expect("event channel open");
            let done = want(&e);
            seen.push(e);
            if done {
                break;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting; saw {seen:?}"));
    seen
}

fn link_in(dir: &tempfile::TempDir) -> PathBuf {
    dir.path().join("ttyIMU")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_sample_arrives_through_a_pty() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let mut master = plug(&link);
    let mut run = start(&link, FirstOpen::FailFast);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;

    let n = 6000u32;
    let mut bytes = vec![0x13, 0xAA, 0x00];
    bytes.extend(frames(0..n));
    // Odd-sized writes: frames cut across reads.
    let writer = tokio::spawn(async move {
        for chunk in bytes.chunks(997) {
            master.write_all(chunk).await.unwrap();
        }
        master.flush().await.unwrap();
        (master, bytes)
    });
    let got = take(&mut run.samples, n as usize).await;
    let (_master, bytes) = writer.await.unwrap();
    let want: Vec<Sample> = (0..n).map(sample).collect();
    assert_eq!(got, want);

    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!(stats.decode.frames, u64::from(n));
    assert_eq!(stats.decode.bytes_skipped, 3);
    assert_eq!(stats.decode.resyncs, 1);
    assert_eq!(stats.decode.lost_samples, 0);
    assert_eq!((stats.connects, stats.reconnects), (1, 0));
    assert_eq!(stats.bytes, bytes.len() as u64);
    // The tee got exactly the bytes on the wire.
    assert_eq!(*run.raw.lock().unwrap(), bytes);
}

/// The source reads in batches: once the port has nothing it lets it fill
/// (`READ_COALESCE`), after a read that returned data it reads again at once. A unit that
/// trickles frames in odd pieces, then a burst, then a trickle again: every
/// sample arrives, in order, whole across the read boundaries, and the tee
/// holds exactly the bytes written.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trickle_and_a_burst_arrive_whole_and_in_order_across_batched_reads() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let mut master = plug(&link);
    let mut run = start(&link, FirstOpen::FailFast);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;

    let n = 3000u32;
    let bytes = frames(0..n);
    let third = bytes.len() / 3;
    let writer = tokio::spawn(async move {
        // Pieces that cut frames anywhere: 1 byte, less than a frame, a frame
        // and a bit, several frames.
        let sizes = [1usize, 7, 39, 40, 41, 97, 200, 13];
        let trickle = |from: usize, to: usize| {
            let mut pieces = Vec::new();
            let (mut at, mut i) = (from, 0);
            while at < to {
                let end = (at + sizes[i % sizes.len()]).min(to);
                pieces.push(at..end);
                at = end;
                i += 1;
            }
            pieces
        };
        for r in trickle(0, third) {
            master.write_all(&bytes[r]).await.unwrap();
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        master.write_all(&bytes[third..2 * third]).await.unwrap();
        for r in trickle(2 * third, bytes.len()) {
            master.write_all(&bytes[r]).await.unwrap();
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        master.flush().await.unwrap();
        (master, bytes)
    });
    let got = take(&mut run.samples, n as usize).await;
    let (_master, bytes) = writer.await.unwrap();
    assert_eq!(got, (0..n).map(sample).collect::<Vec<_>>());

    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!(stats.decode.frames, u64::from(n));
    assert_eq!((stats.decode.lost_samples, stats.decode.bytes_skipped, stats.decode.crc_errors), (0, 0, 0));
    assert_eq!(stats.bytes, bytes.len() as u64);
    assert_eq!(*run.raw.lock().unwrap(), bytes, "the tee holds exactly the bytes written");
}

/// Bytes that sat in the port before the source opened it (what a previous
/// reader left unread: a pty keeps them) are not delivered: the first
/// sample of a connection is the first one written after it opened.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn input_from_before_the_open_is_not_delivered() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let (mut master, keeper) = SerialStream::pair().expect("pty pair");
    point(&link, Path::new(&keeper.name().unwrap()));
    // Stale frames, held in the slave's input queue by the (unread) keeper.
    master.write_all(&frames(0..10)).await.unwrap();
    master.flush().await.unwrap();
    tokio::time::timeout(WAIT, keeper.readable()).await.unwrap().unwrap();

    let mut run = start(&link, FirstOpen::FailFast);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;
    master.write_all(&frames(100..110)).await.unwrap();
    master.flush().await.unwrap();
    let got = take(&mut run.samples, 10).await;
    assert_eq!(got, (100..110).map(sample).collect::<Vec<_>>());
    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!((stats.decode.frames, stats.decode.lost_samples), (10, 0));
    assert_eq!(*run.raw.lock().unwrap(), frames(100..110));
    drop(keeper);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closing_and_reopening_the_far_end_is_survived_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let master = plug(&link);
    let mut run = start(&link, FirstOpen::FailFast);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;

    let k = 2000u32;
    // Written from a task: the source stops reading while its sample channel is full.
    let writer = tokio::spawn(async move {
        let mut master = master;
        master.write_all(&frames(0..k)).await.unwrap();
        master
    });
    // A pty discards unread input when its master closes: wait for delivery first.
    let mut got = take(&mut run.samples, k as usize).await;
    let master = writer.await.unwrap();

    // Unplug: the link dangles first, so the freed /dev/pts/N (which the
    // kernel hands to the next pty opened anywhere) is never opened by mistake.
    point(&link, Path::new("/nonexistent/ttyIMU"));
    drop(master);
    let seen = until(&mut run.events, |e| matches!(e, SourceEvent::Lost { .. })).await;
    let Some(SourceEvent::Lost { reason, .. }) = seen.last() else { unreachable!() };
    assert!(reason.contains("end of stream"), "{reason}");
    // While it is gone the source keeps trying, and says why it fails.
    let seen = until(&mut run.events, |e| matches!(e, SourceEvent::OpenFailed { .. })).await;
    let Some(SourceEvent::OpenFailed { reason, .. }) = seen.last() else { unreachable!() };
    assert!(reason.contains("no such device") && reason.contains("interface.serial.device"), "{reason}");

    // Plug in again: a new pty behind the same path.
    let master = plug(&link);
    let seen = until(&mut run.events, |e| matches!(e, SourceEvent::Reconnected { .. })).await;
    let Some(SourceEvent::Reconnected { attempts, outage_s, .. }) = seen.last() else { unreachable!() };
    assert!(*attempts >= 1 && *outage_s > 0.0, "{attempts} {outage_s}");
    let writer = tokio::spawn(async move {
        let mut master = master;
        master.write_all(&frames(k..2 * k)).await.unwrap();
        master
    });
    got.extend(take(&mut run.samples, k as usize).await);
    let master = writer.await.unwrap();
    let want: Vec<Sample> = (0..2 * k).map(sample).collect();
    assert_eq!(got, want, "every sample, in order, across the reconnect");

    let seen =
        until(&mut run.events, |e| matches!(e, SourceEvent::Stats(s) if s.decode.frames == u64::from(2 * k))).await;
    let Some(SourceEvent::Stats(s)) = seen.last() else { unreachable!() };
    assert_eq!((s.connects, s.reconnects, s.connected), (2, 1, true));
    assert_eq!(s.decode.lost_samples, 0);

    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!(stats.reconnects, 1);
    assert_eq!(stats.decode.frames, u64::from(2 * k));
    assert_eq!(run.raw.lock().unwrap().len(), 2 * k as usize * 40);
    drop(master);
}

#[tokio::test]
async fn a_missing_device_fails_fast_with_what_to_do() {
    let (stx, _srx) = mpsc::channel(8);
    let (etx, _erx) = mpsc::channel(8);
    let err = SerialSource::new("/dev/ttyNOPE_station_test", 921_600)
        .run(stx, etx, CancellationToken::new())
        .await
        .unwrap_err();
    assert!(matches!(err, SerialError::NotFound { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("/dev/ttyNOPE_station_test") && msg.contains("interface.serial.device"), "{msg}");
}

#[tokio::test]
async fn a_file_that_is_not_a_serial_port_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not-a-tty");
    std::fs::write(&path, b"hello").unwrap();
    let (stx, _srx) = mpsc::channel(8);
    let (etx, _erx) = mpsc::channel(8);
    let err = SerialSource::new(&path, 921_600).run(stx, etx, CancellationToken::new()).await.unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("not-a-tty") && msg.contains("serial port"), "{msg}");
}

#[test]
fn permission_denied_says_dialout() {
    // Root ignores file modes, so check the wording on the error itself.
    let e = SerialError::PermissionDenied { device: "/dev/ttyUSB0".into() };
    assert!(e.to_string().contains("dialout"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_device_that_appears_later_is_picked_up_with_retry() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let mut run = start(&link, FirstOpen::Retry);
    until(&mut run.events, |e| matches!(e, SourceEvent::OpenFailed { .. })).await;
    let mut master = plug(&link);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;
    master.write_all(&frames(10..20)).await.unwrap();
    let got = take(&mut run.samples, 10).await;
    assert_eq!(got, (10..20).map(sample).collect::<Vec<_>>());
    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!((stats.connects, stats.reconnects), (1, 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancellation_stops_a_waiting_source() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let _master = plug(&link);
    let mut run = start(&link, FirstOpen::FailFast);
    until(&mut run.events, |e| matches!(e, SourceEvent::Connected { .. })).await;
    run.cancel.cancel();
    let stats = tokio::time::timeout(WAIT, run.task).await.unwrap().unwrap().unwrap();
    assert_eq!(stats.decode.frames, 0);
    assert!(!stats.connected);
}

/// What the reconnect test relies on, measured on this kernel (6.x): when the
/// master closes, the slave reads end-of-file (not EIO), input it had not read
/// yet is discarded, and the `/dev/pts/N` node is gone at once (the number is
/// reused by the next pty opened anywhere). A USB adapter pulled out gives
/// EIO instead; the source treats both as "lost".
#[tokio::test]
async fn pty_master_close_looks_like_an_unplug() {
    use tokio::io::AsyncReadExt;
    let (mut master, mut slave) = SerialStream::pair().unwrap();
    let name = slave.name().unwrap();
    master.write_all(b"never read").await.unwrap();
    master.flush().await.unwrap();
    drop(master);
    assert!(!Path::new(&name).exists(), "{name} still exists");
    let mut buf = [0u8; 64];
    let n = tokio::time::timeout(WAIT, slave.read(&mut buf)).await.unwrap();
    assert!(matches!(n, Ok(0)), "expected end-of-file, got {n:?}");
}

/// A capture file on a disk that fills: the first `room` bytes are kept,
/// then every write fails as a full disk does (ENOSPC).
struct FillingDisk {
    kept: Arc<Mutex<Vec<u8>>>,
    room: usize,
    calls_after_full: Arc<Mutex<u32>>,
}

impl station_drivers::imu::capture::RawSink for FillingDisk {
    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), station_drivers::imu::capture::CaptureError> {
        let mut kept = self.kept.lock().unwrap();
        if kept.len() + bytes.len() > self.room {
            *self.calls_after_full.lock().unwrap() += 1;
            return Err(station_drivers::imu::capture::CaptureError::Write {
                path: PathBuf::from("var/captures/run.bin"),
                source: std::io::Error::from_raw_os_error(28),
            });
        }
        kept.extend_from_slice(bytes);
        Ok(())
    }
}

/// The capture writer fails part way (an injected failing writer): the
/// source says so once, with the writer's reason, stops writing to it, and
/// still delivers every sample (the station decides what a run without its
/// capture is worth: it stops the run).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_writer_that_fails_is_reported_once_and_no_sample_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let link = link_in(&dir);
    let mut master = plug(&link);
    let kept = Arc::new(Mutex::new(Vec::new()));
    let calls_after_full = Arc::new(Mutex::new(0));
    let sink = FillingDisk { kept: kept.clone(), room: 40 * 1000, calls_after_full: calls_after_full.clone() };
    let (stx, mut samples) = mpsc::channel(1024);
    let (etx, mut events) = mpsc::channel(1024);
    let cancel = CancellationToken::new();
    let source = SerialSource::new(&link, 921_600).with_raw_sink(Box::new(sink));
    let task = tokio::spawn(source.run(stx, etx, cancel.clone()));
    until(&mut events, |e| matches!(e, SourceEvent::Connected { .. })).await;
    let n = 5000u32;
    let bytes = frames(0..n);
    let writer = tokio::spawn(async move {
        for chunk in bytes.chunks(4000) {
            master.write_all(chunk).await.unwrap();
        }
        master.flush().await.unwrap();
        master
    });
    let got = take(&mut samples, n as usize).await;
    let _master = writer.await.unwrap();
    assert_eq!(got, (0..n).map(sample).collect::<Vec<_>>());
    cancel.cancel();
    let stats = tokio::time::timeout(WAIT, task).await.unwrap().unwrap().unwrap();
    assert_eq!(stats.decode.lost_samples, 0);
    let mut failures = Vec::new();
    while let Ok(e) = events.try_recv() {
        if let SourceEvent::CaptureFailed { reason } = e {
            failures.push(reason);
        }
    }
    assert_eq!(failures.len(), 1, "{failures:?}");
    assert!(failures[0].contains("run.bin") && failures[0].contains("No space left on device"), "{failures:?}");
    assert_eq!(*calls_after_full.lock().unwrap(), 1, "the source kept writing to a failed capture");
    // What was written before the disk filled is a prefix of the wire bytes, whole frames or not.
    let kept = kept.lock().unwrap();
    assert!(!kept.is_empty() && kept.len() <= 40 * 1000);
    assert_eq!(kept[..], frames(0..n)[..kept.len()]);
}
