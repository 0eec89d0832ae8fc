//! Hostile input to the command line (issue "A station that never hangs"):
//! a listing piped into `head` ends quietly when the pipe closes (no panic,
//! no exit code 101: `station results list | head -1` panicked), and a
//! config or candump file that never ends is refused in bounded memory.

use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};

fn closed_stdout(args: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(concat!(env!("CARGO_MANIFEST_DIR"), "/station.toml"), dir.path().join("station.toml")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the first line is written.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "station {args:?}: {err}");
    assert_ne!(out.status.code(), Some(101), "station {args:?}: {err}");
    // Either the default end of a Unix tool on a closed pipe, or done first.
    assert!(
        out.status.signal() == Some(libc::SIGPIPE) || out.status.success(),
        "station {args:?}: {:?} {err}",
        out.status
    );
}

#[test]
fn listings_into_a_closed_pipe_end_quietly() {
    closed_stdout(&["path", "check"]);
    closed_stdout(&["config", "check", "station.toml"]);
}

#[test]
fn endless_config_and_candump_files_are_refused_in_bounded_memory() {
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_station")).args(args).output().unwrap();
        (
            out.status,
            String::from_utf8_lossy(&out.stderr).into_owned(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    let (status, err, _) = run(&["config", "check", "/dev/zero"]);
    assert!(!status.success() && err.contains("larger than") && err.contains("right file"), "{status:?} {err}");
    // /dev/zero as a candump log: refused after 1 MiB without a line end.
    let (status, err, _) = run(&["decode", "--can", "/dev/zero"]);
    assert!(!status.success() && err.contains("not a candump log"), "{status:?} {err}");
}
