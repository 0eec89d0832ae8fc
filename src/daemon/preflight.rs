//! Before the table moves: every place the run will write is writable and
//! has room for the path's capture. A run that could not keep its data is
//! refused at the start, not found out at the end.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::{Config, InterfaceKind};

/// Bytes of capture per IMU sample: a 40-byte serial frame (docs/icd.md section 1),
/// or three candump lines of about 45 bytes (docs/icd.md section 3).
fn capture_bytes_per_sample(cfg: &Config) -> f64 {
    match cfg.interface.kind {
        InterfaceKind::Can => 3.03 * 45.0,
        _ => station_drivers::imu::frame::SAMPLE_FRAME_LEN as f64,
    }
}

/// What the path's capture needs on disk: rate x nominal duration, with a
/// margin for re-measured dwells, retries and status frames.
pub fn capture_bytes_needed(cfg: &Config) -> u64 {
    let ops = crate::path::compile(&cfg.path, &cfg.table);
    let duration_s = crate::path::nominal_duration_s(&ops);
    let margin = 1.5;
    (cfg.imu.sample_rate_hz * duration_s * capture_bytes_per_sample(cfg) * margin) as u64 + (1 << 20)
}

/// Free bytes for an unprivileged writer on the file system of `dir`.
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "a NUL in the path"))?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a writable statvfs.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

/// A place the run writes that is not writable or has no room: each says
/// which config key and what to do.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("{key} {}: {what}: {source}; fix its path or permissions before the run", .dir.display())]
    Directory { key: &'static str, dir: PathBuf, what: &'static str, source: std::io::Error },
    #[error("store.database {}: cannot write it: {source}; fix its permissions before the run", .path.display())]
    Database { path: PathBuf, source: std::io::Error },
    #[error("capture.dir {}: cannot read its free space: {source}", .dir.display())]
    FreeSpace { dir: PathBuf, source: std::io::Error },
    #[error(
        "capture.dir {} has {:.1} MB free, the path's capture needs about {:.1} MB: free some space or set capture.dir to a larger disk",
        .dir.display(), *.free_bytes as f64 / 1e6, *.needed_bytes as f64 / 1e6
    )]
    NoRoom { dir: PathBuf, free_bytes: u64, needed_bytes: u64 },
}

/// `dir` exists (created if need be) and a file can be written in it.
fn writable_dir(key: &'static str, dir: &Path) -> Result<(), StorageError> {
    let fail = |what: &'static str, source: std::io::Error| StorageError::Directory {
        key,
        dir: dir.to_path_buf(),
        what,
        source,
    };
    std::fs::create_dir_all(dir).map_err(|e| fail("cannot create it", e))?;
    let probe = dir.join(format!(".station-write-check-{}", std::process::id()));
    let written = std::fs::File::create(&probe).and_then(|mut f| f.write_all(b"ok").and_then(|()| f.sync_all()));
    let _ = std::fs::remove_file(&probe);
    written.map_err(|e| fail("cannot write in it", e))
}

/// Capture and results directories writable, the database writable, room
/// for the capture. `cfg` is the run's config (stage 1 has its own path).
pub fn check_storage(cfg: &Config) -> Result<(), StorageError> {
    writable_dir("capture.dir", &cfg.capture.dir)?;
    writable_dir("store.results_dir", &cfg.store.results_dir)?;
    let db = &cfg.store.database;
    std::fs::OpenOptions::new()
        .append(true)
        .open(db)
        .map_err(|source| StorageError::Database { path: db.clone(), source })?;
    if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty()) {
        // SQLite writes its journal beside the database.
        writable_dir("store.database's directory", dir)?;
    }
    let needed_bytes = capture_bytes_needed(cfg);
    let dir = &cfg.capture.dir;
    let free_bytes = free_bytes(dir).map_err(|source| StorageError::FreeSpace { dir: dir.clone(), source })?;
    if free_bytes < needed_bytes {
        return Err(StorageError::NoRoom { dir: dir.clone(), free_bytes, needed_bytes });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_path_needs_its_capture_with_margin() {
        let cfg = Config::default();
        let ops = crate::path::compile(&cfg.path, &cfg.table);
        let raw = cfg.imu.sample_rate_hz * crate::path::nominal_duration_s(&ops) * 40.0;
        let needed = capture_bytes_needed(&cfg) as f64;
        assert!(needed > 1.4 * raw && needed < 1.6 * raw + 2e6, "{needed} for {raw}");
    }

    #[test]
    fn an_unwritable_place_is_named_with_its_key() {
        let dir = tempfile::tempdir().unwrap();
        let blocker = dir.path().join("a-file");
        std::fs::write(&blocker, b"x").unwrap();
        let mut cfg = Config::default();
        cfg.capture.dir = dir.path().join("captures");
        cfg.store.database = dir.path().join("station.db");
        std::fs::write(&cfg.store.database, b"").unwrap();
        cfg.store.results_dir = blocker.join("results");
        let e = check_storage(&cfg).unwrap_err().to_string();
        assert!(e.contains("store.results_dir") && e.contains("cannot create"), "{e}");
        cfg.store.results_dir = dir.path().join("results");
        check_storage(&cfg).unwrap();
        // No probe file is left behind.
        assert_eq!(std::fs::read_dir(&cfg.capture.dir).unwrap().count(), 0);
    }
}
