//! The simulated table on loopback TCP and on a pty.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::{AsRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::pty::{poll_fd, write_all_fd, Written};
use super::scene::{lock, Mover, World};

pub(super) fn serve_tcp(listener: TcpListener, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
    let mut conns = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                tracing::debug!(%peer, "table client connected");
                let (w, st) = (world.clone(), stop.clone());
                conns.push(std::thread::spawn(move || serve_conn(stream, w, st)));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    for c in conns {
        let _ = c.join();
    }
}

/// Longest command line accepted; a longer one is refused and skipped.
pub(super) const MAX_LINE: usize = 1024;

pub(super) fn reply_to(world: &Mutex<World>, raw: &[u8]) -> String {
    if raw.len() > MAX_LINE {
        return "ERR 11 line too long".into();
    }
    let line = String::from_utf8_lossy(raw);
    let mut w = lock(world);
    let (reply, now) = match w.table() {
        Some(t) => (t.handle_line(&line), t.now_s()),
        None => return "ERR 16 no table".into(),
    };
    // Accepted position demands and read-backs, for the injected knock.
    if reply.starts_with("OK") {
        if let Some((word, args)) = line.trim().split_once(char::is_whitespace) {
            let axis = match args.trim().split(',').next().map(str::trim) {
                Some("1") => Some(0),
                Some("2") => Some(1),
                _ => None,
            };
            let World { mover, knock, .. } = &mut *w;
            if let (Some(i), Mover::Table(t)) = (axis, mover) {
                if word.eq_ignore_ascii_case(":DEM:POS") {
                    knock.on_demand(i, now);
                } else if word.eq_ignore_ascii_case(":READ:POS?") {
                    knock.on_read(i, t, now);
                }
            }
        }
    }
    reply
}

pub(super) fn serve_conn(stream: TcpStream, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let _ = stream.set_nodelay(true);
    let Ok(mut out) = stream.try_clone() else { return };
    let mut rd = BufReader::new(stream);
    let mut line = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match rd.read_until(b'\n', &mut line) {
            Ok(0) => return,
            Ok(_) if line.ends_with(b"\n") => {
                let reply = reply_to(&world, &line);
                line.clear();
                if out.write_all(format!("{reply}\r\n").as_bytes()).is_err() {
                    return;
                }
            }
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => return,
        }
        if line.len() > 64 * MAX_LINE {
            line.clear();
        }
    }
}

pub(super) fn serve_table_pty(master: OwnedFd, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
    let fd = master.as_raw_fd();
    let mut line = Vec::new();
    let mut chunk = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        if !poll_fd(fd, libc::POLLIN, 100) {
            continue;
        }
        // SAFETY: reading into a valid buffer from a valid fd.
        let n = unsafe { libc::read(fd, chunk.as_mut_ptr().cast(), chunk.len()) };
        if n <= 0 {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        for &b in &chunk[..n as usize] {
            if b == b'\n' {
                let reply = reply_to(&world, &line);
                line.clear();
                let msg = format!("{reply}\r\n");
                if write_all_fd(fd, msg.as_bytes(), &stop) == Written::Stopped {
                    return;
                }
            } else if line.len() <= MAX_LINE {
                line.push(b);
            }
        }
    }
}
