//! Storage that cannot keep a run's data (issue "A station that never
//! hangs"): a capture disk too small is refused before anything moves; one
//! that fills during the run stops it at once, with the reason stored
//! (before, the capture stopped 5 s in and the run went on for the whole
//! path); a results directory that goes away loses no result. The disk
//! tests mount a small tmpfs, so they need root (as CI runs); they fail,
//! never skip, without it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod station_support;

use station::config::Config;
use station::store::{RunStatus, Store};

use station_support::{in_dir, run_job};

/// A small tmpfs, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Self {
        std::fs::create_dir_all(at).unwrap();
        let o = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(at).output();
        match o {
            Ok(o) if o.status.success() => Tmpfs(at.to_path_buf()),
            Ok(o) => panic!(
                "this test mounts a small tmpfs to fill the capture disk and needs root (CI runs as root): mount said {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ),
            Err(e) => panic!("this test needs `mount` (util-linux) and root: {e}"),
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn stored_status(db: &Path, run: i64) -> RunStatus {
    Store::open(db).unwrap().get(run).unwrap().status()
}

#[test]
fn a_capture_disk_without_room_for_the_path_is_refused_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    let captures = dir.path().join("captures");
    let _fs = Tmpfs::mount(&captures, "1m");
    let mut cfg = in_dir(Config::default(), dir.path());
    cfg.capture.dir = captures.clone();
    let db = cfg.store.database.clone();
    let rr = run_job(cfg, "SN-SMALL", Duration::from_secs(60));
    assert_eq!(rr.status, "failed", "{:?}", rr.reason);
    let why = rr.reason.unwrap_or_default();
    assert!(why.contains("capture.dir") && why.contains("MB free") && why.contains("needs about"), "{why}");
    // Refused before the capture (or the simulator, or the table) started.
    assert_eq!(std::fs::read_dir(&captures).unwrap().count(), 0);
    assert!(rr.capture_path.is_none());
    assert!(matches!(stored_status(&db, rr.run), RunStatus::Failed(r) if r.contains("MB free")));
}

#[test]
fn a_capture_disk_that_fills_during_the_run_stops_it_at_once_with_the_reason_stored() {
    let dir = tempfile::tempdir().unwrap();
    let captures = dir.path().join("captures");
    // Room for the path at the start (about 200 MB needed), then filled.
    let _fs = Tmpfs::mount(&captures, "256m");
    let mut cfg = in_dir(Config::default(), dir.path());
    cfg.capture.dir = captures.clone();
    let db = cfg.store.database.clone();
    let filler = std::thread::spawn(move || fill_once_capturing(&captures));
    let t0 = Instant::now();
    let rr = run_job(cfg, "SN-FULL", Duration::from_secs(120));
    let took = t0.elapsed();
    let filled_at = filler.join().unwrap();
    assert_eq!(rr.status, "failed", "{:?}", rr.reason);
    let why = rr.reason.unwrap_or_default();
    assert!(why.contains("raw capture could not be written") && why.contains("capture.dir"), "{why}");
    // The default path takes about 35 s at 50x; the run stops within seconds of the disk filling.
    assert!(took < filled_at + Duration::from_secs(10), "stopped {took:?} after the start, disk full at {filled_at:?}");
    assert!(
        matches!(stored_status(&db, rr.run), RunStatus::Failed(r) if r.contains("raw capture could not be written"))
    );
}

/// Wait for the capture to start, then fill its file system; returns when.
fn fill_once_capturing(captures: &Path) -> Duration {
    let t0 = Instant::now();
    let capturing = || {
        std::fs::read_dir(captures).ok().is_some_and(|d| {
            d.flatten()
                .any(|e| e.path().extension().is_some_and(|x| x == "bin") && e.metadata().is_ok_and(|m| m.len() > 0))
        })
    };
    while !capturing() {
        assert!(t0.elapsed() < Duration::from_secs(60), "the capture never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    use std::io::Write;
    let mut f = std::fs::File::create(captures.join("filler")).unwrap();
    let block = vec![0u8; 1 << 20];
    while f.write_all(&block).is_ok() {}
    t0.elapsed()
}

#[test]
fn a_results_directory_gone_at_the_end_loses_no_result() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = in_dir(Config::default(), dir.path());
    let (db, results, captures) = (cfg.store.database.clone(), cfg.store.results_dir.clone(), cfg.capture.dir.clone());
    // Once the run is under way, the results directory becomes a file: the
    // result file cannot be written (as root, permissions would not stop it).
    let breaker = std::thread::spawn(move || {
        let t0 = Instant::now();
        while std::fs::read_dir(&captures).ok().is_none_or(|mut d| d.next().is_none()) {
            assert!(t0.elapsed() < Duration::from_secs(60), "the run never started");
            std::thread::sleep(Duration::from_millis(20));
        }
        std::fs::remove_dir_all(&results).unwrap();
        std::fs::write(&results, b"not a directory").unwrap();
    });
    let rr = run_job(cfg, "SN-NODIR", Duration::from_secs(180));
    breaker.join().unwrap();
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let why = rr.reason.clone().unwrap_or_default();
    assert!(why.contains("result file could not be written") && why.contains("kept in the store"), "{why}");
    assert!(rr.result_path.is_none() && rr.result.is_some());
    // In the store, whole, and the row ended.
    let rec = Store::open(&db).unwrap().get(rr.run).unwrap();
    assert_eq!(rec.status(), RunStatus::Completed);
    let stored = rec.result.expect("the result is in the store");
    assert_eq!(stored["imu"]["serial_number"], "SN-NODIR");
    assert_eq!(stored, serde_json::to_value(rr.result.as_deref().unwrap()).unwrap());
    // No temporary file anywhere under the run's directory.
    let tmp = walk(dir.path()).into_iter().find(|p| p.to_string_lossy().ends_with(".tmp"));
    assert!(tmp.is_none(), "{tmp:?}");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        }
        out.push(p);
    }
    out
}
