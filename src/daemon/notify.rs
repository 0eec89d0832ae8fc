//! The systemd notification protocol (sd_notify(3)): one datagram per
//! message to `$NOTIFY_SOCKET`, only when systemd set it.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub struct Notifier {
    socket: Option<(UnixDatagram, NotifyAddr)>,
    /// Half the watchdog period, when systemd asked for a watchdog.
    watchdog_every: Option<Duration>,
    last_watchdog: Mutex<Option<Instant>>,
}

enum NotifyAddr {
    Path(PathBuf),
    /// Linux abstract namespace (`@name`).
    Abstract(Vec<u8>),
}

impl Notifier {
    /// From `NOTIFY_SOCKET` and `WATCHDOG_USEC`/`WATCHDOG_PID`; a no-op outside systemd.
    pub fn from_env() -> Self {
        let socket = std::env::var_os("NOTIFY_SOCKET").and_then(|s| {
            let s = s.to_string_lossy().into_owned();
            let addr = match s.strip_prefix('@') {
                Some(name) => NotifyAddr::Abstract(name.as_bytes().to_vec()),
                None if s.starts_with('/') => NotifyAddr::Path(PathBuf::from(s)),
                None => return None,
            };
            UnixDatagram::unbound().ok().map(|d| (d, addr))
        });
        let pid_ok = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let watchdog_every = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && pid_ok)
            .map(|u| Duration::from_micros(u / 2));
        Self { socket, watchdog_every, last_watchdog: Mutex::new(None) }
    }

    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog_every
    }

    fn send(&self, msg: &str) {
        let Some((sock, addr)) = &self.socket else { return };
        let r = match addr {
            NotifyAddr::Path(p) => sock.send_to(msg.as_bytes(), p),
            NotifyAddr::Abstract(name) => {
                use std::os::linux::net::SocketAddrExt;
                std::os::unix::net::SocketAddr::from_abstract_name(name)
                    .and_then(|a| sock.send_to_addr(msg.as_bytes(), &a))
            }
        };
        if let Err(e) = r {
            tracing::debug!("sd_notify: {e}");
        }
    }

    pub fn ready(&self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={}", one_line(status)));
    }

    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={}", one_line(status)));
    }

    pub fn stopping(&self) {
        self.send("STOPPING=1");
    }

    /// `WATCHDOG=1`, at most every half period (cheap to call per batch).
    pub fn watchdog(&self) {
        let Some(every) = self.watchdog_every else { return };
        let mut last = self.last_watchdog.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        if last.is_some_and(|t| now.duration_since(t) < every / 2) {
            return;
        }
        *last = Some(now);
        self.send("WATCHDOG=1");
    }
}

fn one_line(s: &str) -> String {
    s.replace('\n', " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sends_datagrams_to_notify_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = Notifier {
            socket: Some((UnixDatagram::unbound().unwrap(), NotifyAddr::Path(path))),
            watchdog_every: Some(Duration::from_secs(10)),
            last_watchdog: Mutex::new(None),
        };
        n.ready("step 1\nof 6");
        n.watchdog();
        n.watchdog(); // throttled
        n.status("x");
        let mut buf = [0u8; 256];
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1\nSTATUS=step 1 of 6");
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"WATCHDOG=1");
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"STATUS=x");
    }
}
