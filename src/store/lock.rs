//! One station per store: an exclusive `flock` on `<database>.lock`, held
//! for the life of `station run` and `station daemon`. A second station on
//! the same store is refused before it touches the table, the control
//! socket or any run's row; readers (`results`, `report`) take no lock and
//! can ask whether a live station holds it.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("another station (pid {pid}) is using the store {database}: one station per store. Start a calibration on it with `station ctl start`, or give this one its own store.database")]
    Held { pid: String, database: PathBuf },
    #[error("cannot open the store's lock file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Held while alive; released when dropped (or when the process dies).
#[derive(Debug)]
pub struct StoreLock {
    _file: File,
}

pub fn lock_path(database: &Path) -> PathBuf {
    let mut p = database.as_os_str().to_owned();
    p.push(".lock");
    PathBuf::from(p)
}

fn try_flock(f: &File) -> std::io::Result<bool> {
    // SAFETY: flock on a file descriptor this File owns.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

impl StoreLock {
    /// Take the store for this process, or say who has it.
    pub fn acquire(database: &Path) -> Result<Self, LockError> {
        let path = lock_path(database);
        let io = |source| LockError::Io { path: path.clone(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut f = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        if !try_flock(&f).map_err(io)? {
            let mut pid = String::new();
            let _ = f.read_to_string(&mut pid);
            let pid = pid.trim().chars().filter(char::is_ascii_digit).take(10).collect::<String>();
            let pid = if pid.is_empty() { "unknown".into() } else { pid };
            return Err(LockError::Held { pid, database: database.to_path_buf() });
        }
        f.set_len(0).map_err(io)?;
        f.rewind().map_err(io)?;
        writeln!(f, "{}", std::process::id()).map_err(io)?;
        f.flush().map_err(io)?;
        Ok(Self { _file: f })
    }

    /// Whether a live station holds the store now (without taking it).
    pub fn is_held(database: &Path) -> bool {
        let Ok(f) = File::open(lock_path(database)) else { return false };
        match try_flock(&f) {
            // Taken and released at once (dropping `f` closes it).
            Ok(true) => false,
            Ok(false) => true,
            Err(_) => false,
        }
    }
}
