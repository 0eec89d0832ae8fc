//! Pty plumbing: raw ptys, polling, writing with a stop flag, symlinks.

use std::ffi::CStr;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::error::ServeError;

/// A pty pair in raw mode: (master, slave path). The slave is closed again
/// (its raw settings stay with the pty) so a reader can open it exclusively,
/// and reopen it, like a real port.
pub(super) fn open_pty(what: &'static str) -> Result<(OwnedFd, PathBuf), ServeError> {
    let err = |source| ServeError::Pty { what, source };
    let (mut m, mut s) = (-1, -1);
    // SAFETY: openpty writes two fds into the out-parameters; null name,
    // termios and winsize pointers are allowed.
    let r = unsafe { libc::openpty(&mut m, &mut s, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    if r != 0 {
        return Err(err(std::io::Error::last_os_error()));
    }
    // SAFETY: both fds were just returned by openpty and are owned here.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
    // SAFETY: plain termios calls on a valid fd with a zeroed struct.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(slave.as_raw_fd(), &mut t) != 0 {
            return Err(err(std::io::Error::last_os_error()));
        }
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t) != 0 {
            return Err(err(std::io::Error::last_os_error()));
        }
        let flags = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
        libc::fcntl(master.as_raw_fd(), libc::F_SETFL, flags | libc::O_NONBLOCK);
    }
    let mut buf = [0 as libc::c_char; 256];
    // SAFETY: ttyname_r writes a NUL-terminated name into buf of the given length.
    let r = unsafe { libc::ttyname_r(slave.as_raw_fd(), buf.as_mut_ptr(), buf.len()) };
    if r != 0 {
        return Err(err(std::io::Error::from_raw_os_error(r)));
    }
    // SAFETY: ttyname_r succeeded, so buf holds a NUL-terminated string.
    let name = unsafe { CStr::from_ptr(buf.as_ptr()) }.to_string_lossy().into_owned();
    drop(slave);
    Ok((master, PathBuf::from(name)))
}

/// Wait until `fd` is ready for `events` or `ms` pass. A pty master with no
/// slave open reports a hang-up at once: then wait the `ms` here instead, so
/// that nobody-reading is a pause, not a spin.
pub(super) fn poll_fd(fd: i32, events: i16, ms: i32) -> bool {
    let mut p = libc::pollfd { fd, events, revents: 0 };
    // SAFETY: one valid pollfd.
    let r = unsafe { libc::poll(&mut p, 1, ms) };
    if r > 0 && p.revents & events != 0 {
        return true;
    }
    if r > 0 {
        std::thread::sleep(Duration::from_millis(ms as u64));
    }
    false
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Written {
    All,
    /// Nobody has the device open: the bytes go nowhere, like a serial line
    /// with no listener.
    NoReader,
    Stopped,
    Failed,
}

/// Write all of `buf` to the non-blocking master, waiting for a slow reader
/// (back-pressure) but not for an absent one.
pub(super) fn write_all_fd(fd: i32, mut buf: &[u8], stop: &AtomicBool) -> Written {
    while !buf.is_empty() {
        if stop.load(Ordering::Relaxed) {
            return Written::Stopped;
        }
        let mut p = libc::pollfd { fd, events: libc::POLLOUT, revents: 0 };
        // SAFETY: one valid pollfd.
        let r = unsafe { libc::poll(&mut p, 1, 50) };
        if r > 0 && p.revents & libc::POLLHUP != 0 {
            return Written::NoReader;
        }
        if r <= 0 || p.revents & libc::POLLOUT == 0 {
            continue;
        }
        // SAFETY: writing from a valid slice to a valid fd.
        let n = unsafe { libc::write(fd, buf.as_ptr().cast(), buf.len()) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            tracing::warn!("mock IMU pty write failed: {e}");
            return Written::Failed;
        }
        buf = &buf[n as usize..];
    }
    Written::All
}

pub(super) fn relink(link: &Path, target: &Path) -> Result<(), ServeError> {
    let mut tmp = link.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)
        .and_then(|()| std::fs::rename(&tmp, link))
        .map_err(|source| ServeError::Link { path: link.to_path_buf(), source })
}
