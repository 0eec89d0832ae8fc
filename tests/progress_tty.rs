//! The live progress line on an 80-column terminal (issue "A newcomer's
//! first hour"): redrawn in place, it must never wrap, or `\r` clears only
//! its last row and the screen fills with half-lines.

use std::io::Read;
use std::os::fd::{FromRawFd, OwnedFd};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod station_support;

use station::config::Config;

/// A pty of `cols` x 24: (master, slave).
fn pty(cols: u16) -> (OwnedFd, OwnedFd) {
    let (mut master, mut slave) = (0, 0);
    let ws = libc::winsize { ws_row: 24, ws_col: cols, ws_xpixel: 0, ws_ypixel: 0 };
    // SAFETY: openpty writes two new descriptors; the name and termios pointers may be null.
    let r = unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), &ws) };
    assert_eq!(r, 0, "openpty");
    // SAFETY: both descriptors are new and ours.
    unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) }
}

/// Drop ANSI CSI sequences (`ESC [ ... letter`).
fn strip_csi(s: &str) -> String {
    let mut out = String::new();
    let mut it = s.chars().peekable();
    while let Some(c) = it.next() {
        if c == '\u{1b}' && it.peek() == Some(&'[') {
            it.next();
            for d in it.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[test]
fn the_progress_line_fits_an_80_column_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = station_support::in_dir(Config::default(), dir.path());
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let (master, slave) = pty(80);
    let mut child = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["run", "--config"])
        .arg(&conf)
        .stdin(Stdio::null())
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    drop(slave);
    // 10 s of the run, read as the terminal would receive it.
    let reader = std::thread::spawn(move || {
        let mut f = std::fs::File::from(master);
        let (mut all, mut buf) = (Vec::new(), [0u8; 4096]);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            match f.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => all.extend_from_slice(&buf[..n]),
            }
        }
        all
    });
    std::thread::sleep(Duration::from_secs(10));
    // SAFETY: signalling our own child; it stops safely on SIGINT.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let _ = child.wait();
    let screen = String::from_utf8_lossy(&reader.join().unwrap()).into_owned();
    let progress: Vec<String> = screen.split(['\r', '\n']).map(strip_csi).filter(|l| l.starts_with("step ")).collect();
    assert!(progress.len() > 5, "no progress in 10 s: {screen:?}");
    let widest = progress.iter().map(|l| l.chars().count()).max().unwrap();
    assert!(widest < 80, "a progress line of {widest} columns wraps an 80-column terminal: {progress:?}");
    // Redrawn in place: the progress shares one row, not one row each.
    let rows_with_progress = screen.split('\n').filter(|r| r.contains("step ")).count();
    assert!(rows_with_progress <= 2, "{rows_with_progress} rows hold progress");
}
