//! A capture directory on a full file system stops the run at once, with the
//! reason stored (issue "A station that never hangs"): before, the capture
//! stopped 5 s in and the run went on for the whole path, failing at the
//! end. The test mounts a 1 MiB tmpfs, so it needs root (as CI runs); it
//! fails, never skips, without it.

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

#[test]
fn a_full_capture_disk_stops_the_run_at_once_with_the_reason_stored() {
    let dir = tempfile::tempdir().unwrap();
    let captures = dir.path().join("captures");
    let _fs = Tmpfs::mount(&captures, "1m");
    let mut cfg = in_dir(Config::default(), dir.path());
    cfg.capture.dir = captures;
    let db = cfg.store.database.clone();
    let t0 = Instant::now();
    let rr = run_job(cfg, "SN-FULL", Duration::from_secs(120));
    let took = t0.elapsed();
    assert_eq!(rr.status, "failed", "{:?}", rr.reason);
    let why = rr.reason.unwrap_or_default();
    assert!(why.contains("raw capture could not be written") && why.contains("capture.dir"), "{why}");
    // The default path takes about 35 s at 50x; 1 MiB of capture is a fraction of a second of it.
    assert!(took < Duration::from_secs(15), "stopped after {took:?}");
    let store = Store::open(&db).unwrap();
    let rec = store.get(rr.run).unwrap();
    match rec.status() {
        RunStatus::Failed(stored) => assert!(stored.contains("raw capture could not be written"), "{stored}"),
        other => panic!("stored as {other:?}"),
    }
}
