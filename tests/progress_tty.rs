//! The progress display on an 80-column terminal (issue "A newcomer's
//! first hour"): redrawn in place, it must never wrap, or `\r` clears only
//! its last row and the screen fills with half-lines. The output is read
//! through a terminal screen model (vt100) as a terminal would show it.

use std::io::Read;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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

/// What the child wrote to the pty, chunk by chunk as it arrived, until it
/// closes the pty; `stop_after` sends SIGINT after that long (a run).
fn on_pty(args: &[&str], conf: &Path, cwd: &Path, stop_after: Option<Duration>) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let (master, slave) = pty(80);
    let mut child = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .arg("--config")
        .arg(conf)
        .current_dir(cwd)
        .env_remove("COLUMNS")
        .stdin(Stdio::null())
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    drop(slave);
    let chunks = Arc::new(Mutex::new(Vec::new()));
    let reader = {
        let chunks = chunks.clone();
        std::thread::spawn(move || {
            let mut f = std::fs::File::from(master);
            let mut buf = [0u8; 4096];
            // EIO once the child has exited and the slave is closed.
            while let Ok(n @ 1..) = f.read(&mut buf) {
                chunks.lock().unwrap().push(buf[..n].to_vec());
            }
        })
    };
    let before_stop = match stop_after {
        Some(d) => {
            std::thread::sleep(d);
            let seen = chunks.lock().unwrap().clone();
            // SAFETY: signalling our own child; it stops safely on SIGINT.
            unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
            seen
        }
        None => Vec::new(),
    };
    let status = child.wait().unwrap();
    reader.join().unwrap();
    if stop_after.is_none() {
        assert!(status.success(), "station {args:?}: {status}");
    }
    let all = chunks.lock().unwrap().clone();
    (before_stop, all)
}

/// The screen's rows after each chunk, on an 80 x 24 terminal.
fn screens(chunks: &[Vec<u8>]) -> Vec<Vec<String>> {
    let mut term = vt100::Parser::new(24.try_into().unwrap(), 80.try_into().unwrap(), 0);
    chunks
        .iter()
        .map(|c| {
            term.process(c);
            term.screen().rows(0, 80).collect()
        })
        .collect()
}

/// The most rows holding progress (`is_progress`) on the screen at any time.
fn most_progress_rows(screens: &[Vec<String>], is_progress: &dyn Fn(&str) -> bool) -> usize {
    screens.iter().map(|rows| rows.iter().filter(|r| is_progress(r)).count()).max().unwrap_or(0)
}

/// Distinct drawings of the bar (its 20 columns of `#`, `>` and `-`) in the output.
fn bar_drawings(chunks: &[Vec<u8>]) -> usize {
    let text = String::from_utf8_lossy(&chunks.concat()).into_owned();
    let bars: std::collections::BTreeSet<String> = text
        .split(['\r', '\n'])
        .map(strip_csi)
        .filter_map(|l| l.get(..20).filter(|b| b.chars().all(|c| "#>-".contains(c))).map(str::to_string))
        .collect();
    bars.len()
}

#[test]
fn after_10_s_of_a_run_the_screen_holds_at_most_two_progress_rows() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = station_support::in_dir(Config::default(), dir.path());
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let (at_10_s, _) = on_pty(&["run"], &conf, dir.path(), Some(Duration::from_secs(10)));
    let screens = screens(&at_10_s);
    let last = screens.last().expect("no output in 10 s");
    // A prompt printed above the bar (">>> step 3: re-mount ...") is a
    // message, not a progress row: the run reaches it within 10 s.
    let is_progress =
        |r: &str| !r.starts_with(">>>") && (r.contains("step ") || r.contains("1-sigma") || r.contains("align"));
    let rows = last.iter().filter(|r| is_progress(r)).count();
    assert!((1..=2).contains(&rows), "{rows} progress rows after 10 s:\n{}", last.join("\n"));
    // Never more than two on the way, and redrawn, not printed once.
    assert!(most_progress_rows(&screens, &is_progress) <= 2, "{}", last.join("\n"));
    assert!(bar_drawings(&at_10_s) >= 2, "the bar was not redrawn in 10 s:\n{}", last.join("\n"));
    let rendered = String::from_utf8_lossy(&at_10_s.concat()).matches("step ").count();
    assert!(rendered > 5, "no progress in 10 s:\n{}", last.join("\n"));
    // Nothing wrapped: each progress row is the bar's row or the sigmas' own row.
    for rows in &screens {
        for r in rows.iter().filter(|r| is_progress(r)) {
            let bar_row = r.get(..20).is_some_and(|b| b.chars().all(|c| "#>-".contains(c)));
            assert!(bar_row || r.starts_with("1-sigma"), "a wrapped progress row {r:?}:\n{}", rows.join("\n"));
        }
    }
}

#[test]
fn sim_replay_and_path_check_show_a_redrawn_bar_on_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = station_support::in_dir(Config::default(), dir.path());
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let cases: [(&[&str], &str, usize); 3] = [
        (&["sim", "--out", "run.bin"], "simulating", 1),
        (&["replay", "run.bin", "--out", "result.json", "--stage1", "none"], "replay pass", 2),
        (&["path", "check"], "path check", 1),
    ];
    for (args, marker, rows_allowed) in cases {
        let (_, all) = on_pty(args, &conf, dir.path(), None);
        let screens = screens(&all);
        let is_progress = |r: &str| r.contains(marker) || r.contains("1-sigma bias");
        let last = screens.last().unwrap().join("\n");
        assert!(bar_drawings(&all) >= 3, "{args:?}: no bar redrawn:\n{last}");
        let most = most_progress_rows(&screens, &is_progress);
        assert!((1..=rows_allowed).contains(&most), "{args:?}: {most} progress rows at once:\n{last}");
        // Cleared before the result is printed where it was.
        assert!(!screens.last().unwrap().iter().any(|r| is_progress(r)), "{args:?}: the bar stays:\n{last}");
    }
}
