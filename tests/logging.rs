//! Where the log goes (issue "A station that never hangs", Logs): ANSI
//! colour only on a terminal and never with `NO_COLOR`; under systemd
//! (`JOURNAL_STREAM` naming stderr) structured journald entries with
//! priorities, or plain `<N>`-prefixed lines without timestamps when the
//! journald socket cannot be opened. Every case runs the built binary with
//! its stderr on a real pipe or pty.
//!
//! The two journal cases run the binary in a private mount namespace
//! (`unshare`) with a tmpfs over `/run`, so the host's own journald (if
//! any) is out of reach and the fake one is the only one: as root (CI) or,
//! elsewhere, in a user namespace. They fail, never skip, without it.

use std::ffi::OsStr;
use std::fs::File;
use std::io::{BufReader, Read};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::fs::MetadataExt;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use station::logging::{journal_stream_matches, syslog_priority, use_colour};
use station::store::{NewRun, Store};

const ESC: u8 = 0x1b;

/// The binary, with none of the variables that choose the log's form
/// inherited from the test's own environment.
fn station(dir: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_station"));
    c.current_dir(dir).stdin(Stdio::null()).stdout(Stdio::null());
    for v in ["RUST_LOG", "NO_COLOR", "JOURNAL_STREAM", "STATION_CONFIG", "NOTIFY_SOCKET", "WATCHDOG_USEC"] {
        c.env_remove(v);
    }
    c
}

/// A command that logs at once and exits: `results list` in an empty
/// directory notes at INFO that there is no ./station.toml (and then fails:
/// there is no run history).
fn logs_and_exits(dir: &Path) -> Command {
    let mut c = station(dir);
    c.args(["results", "list"]);
    c
}

fn pipe() -> (File, OwnedFd) {
    let mut fds = [0; 2];
    // SAFETY: pipe2 writes two new descriptors into `fds`, owned from here on.
    assert_eq!(unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) }, 0, "pipe2");
    // SAFETY: both are fresh descriptors that nothing else owns.
    unsafe { (File::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) }
}

/// `DEV:INODE` of a descriptor, as systemd puts it in `JOURNAL_STREAM`.
fn journal_stream_of(fd: &OwnedFd) -> String {
    let m = File::from(fd.try_clone().unwrap()).metadata().unwrap();
    format!("{}:{}", m.dev(), m.ino())
}

/// Run `cmd` with stderr on a fresh pipe; `JOURNAL_STREAM` is set to what
/// `journal_stream` returns for that pipe. Returns stderr.
fn stderr_on_a_pipe(mut cmd: Command, journal_stream: impl FnOnce(&OwnedFd) -> Option<String>) -> Vec<u8> {
    let (mut read, write) = pipe();
    if let Some(v) = journal_stream(&write) {
        cmd.env("JOURNAL_STREAM", v);
    }
    cmd.stderr(Stdio::from(write));
    let mut child = cmd.spawn().unwrap();
    drop(cmd); // our copy of the write end: EOF once the child is gone
    let mut err = Vec::new();
    read.read_to_end(&mut err).unwrap();
    child.wait().unwrap();
    err
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn has_timestamp(line: &str) -> bool {
    // 2026-12-15T05:08:31.733932Z
    let b = line.as_bytes();
    b.windows(11).any(|w| {
        w[..4].iter().all(u8::is_ascii_digit)
            && w[4] == b'-'
            && w[5..7].iter().all(u8::is_ascii_digit)
            && w[7] == b'-'
            && w[8..10].iter().all(u8::is_ascii_digit)
            && w[10] == b'T'
    })
}

#[test]
fn stderr_on_a_pipe_has_no_ansi() {
    let dir = tempfile::tempdir().unwrap();
    let err = stderr_on_a_pipe(logs_and_exits(dir.path()), |_| None);
    let t = text(&err);
    assert!(t.contains(" INFO "), "the command logged nothing, so nothing is tested: {t:?}");
    assert!(!err.contains(&ESC), "ANSI escape on a pipe: {t:?}");
    // Not a journal: the usual lines, with their timestamp and no priority prefix.
    let line = t.lines().find(|l| l.contains(" INFO ")).unwrap();
    assert!(has_timestamp(line) && !line.starts_with('<'), "{line:?}");
}

#[test]
fn journal_stream_that_names_another_stream_is_not_the_journal() {
    // What a process inherits when its parent's stderr went to the journal
    // and its own goes elsewhere: the variable names the parent's stream.
    let (_other_read, other_write) = pipe();
    let other = journal_stream_of(&other_write);
    for value in [other.as_str(), "1:1", "not-a-stream", ""] {
        let dir = tempfile::tempdir().unwrap();
        let err = stderr_on_a_pipe(logs_and_exits(dir.path()), |_| Some(value.to_string()));
        let t = text(&err);
        assert!(t.contains(" INFO "), "JOURNAL_STREAM={value:?}: the command logged nothing: {t:?}");
        assert!(!err.contains(&ESC), "JOURNAL_STREAM={value:?}: ANSI escape on a pipe: {t:?}");
        assert!(!t.contains("journald"), "JOURNAL_STREAM={value:?} taken for the journal: {t:?}");
        let line = t.lines().find(|l| l.contains(" INFO ")).unwrap();
        assert!(has_timestamp(line) && !line.starts_with('<'), "JOURNAL_STREAM={value:?}: {line:?}");
    }
}

/// Run `cmd` with stderr on a new pty; returns what the master read.
fn stderr_on_a_pty(mut cmd: Command) -> Vec<u8> {
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes two new descriptors; the name and settings pointers may be null.
    let rc =
        unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    for fd in [master, slave] {
        // SAFETY: fcntl on descriptors we own; the child gets the slave as fd 2 only.
        unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
    }
    // SAFETY: fresh descriptors that nothing else owns.
    let (mut master, slave) = unsafe { (File::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    assert!(
        // SAFETY: isatty on a descriptor we own.
        unsafe { libc::isatty(slave.as_raw_fd()) } == 1,
        "the pty slave is a terminal"
    );
    cmd.stderr(Stdio::from(slave));
    let mut child = cmd.spawn().unwrap();
    drop(cmd); // our copy of the slave: EIO on the master once the child is gone
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match master.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => out.extend_from_slice(&buf[..n]),
            Err(e) if e.raw_os_error() == Some(libc::EIO) => break,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => panic!("reading the pty: {e}"),
        }
    }
    child.wait().unwrap();
    out
}

#[test]
fn stderr_on_a_terminal_is_coloured_unless_no_color() {
    let dir = tempfile::tempdir().unwrap();
    let coloured = stderr_on_a_pty(logs_and_exits(dir.path()));
    assert!(text(&coloured).contains("INFO"), "the command logged nothing: {:?}", text(&coloured));
    assert!(coloured.contains(&ESC), "no colour on a terminal: {:?}", text(&coloured));

    let mut cmd = logs_and_exits(dir.path());
    cmd.env("NO_COLOR", "1");
    let plain = stderr_on_a_pty(cmd);
    assert!(text(&plain).contains("INFO"), "the command logged nothing: {:?}", text(&plain));
    assert!(!plain.contains(&ESC), "colour on a terminal with NO_COLOR=1: {:?}", text(&plain));

    // NO_COLOR="" is as if unset (no-color.org).
    let mut cmd = logs_and_exits(dir.path());
    cmd.env("NO_COLOR", "");
    assert!(stderr_on_a_pty(cmd).contains(&ESC), "NO_COLOR= (empty) turned colour off");
}

#[test]
fn journal_stream_matching() {
    assert!(journal_stream_matches("8:12345", 8, 12345));
    assert!(journal_stream_matches("0:0", 0, 0));
    assert!(journal_stream_matches(&format!("{}:{}", u64::MAX, u64::MAX), u64::MAX, u64::MAX));
    // Another stream.
    assert!(!journal_stream_matches("8:12346", 8, 12345));
    assert!(!journal_stream_matches("9:12345", 8, 12345));
    assert!(!journal_stream_matches("12345:8", 8, 12345));
    // Not DEV:INODE in decimal.
    for bad in [
        "",
        ":",
        "8",
        "8:",
        ":12345",
        "8:12345:",
        "8:12345:0",
        " 8:12345",
        "8:12345 ",
        "8 :12345",
        "+8:12345",
        "-8:12345",
        "0x8:12345",
        "8:0x3039",
        "8;12345",
        "18446744073709551616:12345",
    ] {
        assert!(!journal_stream_matches(bad, 8, 12345), "{bad:?} matched");
    }
    // Leading zeros are still the same decimal number.
    assert!(journal_stream_matches("08:012345", 8, 12345));
}

#[test]
fn colour_and_priority_rules() {
    assert!(use_colour(true, None));
    assert!(use_colour(true, Some(OsStr::new(""))));
    assert!(!use_colour(true, Some(OsStr::new("1"))));
    assert!(!use_colour(true, Some(OsStr::new("0"))), "any non-empty NO_COLOR turns colour off");
    assert!(!use_colour(false, None));
    use tracing::Level;
    let p: Vec<u8> = [Level::ERROR, Level::WARN, Level::INFO, Level::DEBUG, Level::TRACE].map(syslog_priority).into();
    assert_eq!(p, [3, 4, 5, 6, 7]);
}

/// `cmd` run by `unshare` in its own mount namespace with an empty tmpfs
/// over `/run` and, when `journald` is given, that directory bind-mounted
/// on `/run/systemd/journal` (where journald's socket lives).
fn with_private_run(cmd: Command, journald: Option<&Path>) -> Command {
    const SCRIPT: &str = r#"
        mount -t tmpfs tmpfs /run || exit 97
        if [ -n "$1" ]; then
            mkdir -p /run/systemd/journal && mount --bind "$1" /run/systemd/journal || exit 98
        fi
        shift
        exec "$@""#;
    let mut u = Command::new("unshare");
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        u.args(["--user", "--map-root-user"]);
    }
    u.args(["--mount", "--propagation", "private", "sh", "-c", SCRIPT, "sh"]);
    u.arg(journald.map_or(OsStr::new(""), |p| p.as_os_str()));
    u.arg(cmd.get_program()).args(cmd.get_args());
    u.current_dir(cmd.get_current_dir().unwrap()).stdin(Stdio::null()).stdout(Stdio::null());
    for (k, v) in cmd.get_envs() {
        match v {
            Some(v) => u.env(k, v),
            None => u.env_remove(k),
        };
    }
    u
}

#[test]
fn under_the_journal_without_journald_plain_lines_with_priorities() {
    let dir = tempfile::tempdir().unwrap();
    let cmd = with_private_run(logs_and_exits(dir.path()), None);
    let err = stderr_on_a_pipe(cmd, |w| Some(journal_stream_of(w)));
    let t = text(&err);
    assert!(!err.contains(&ESC), "ANSI escape for the journal: {t:?}");
    let lines: Vec<&str> = t.lines().collect();
    let first = lines.first().copied().unwrap_or_default();
    assert!(
        first.starts_with("<4>") && first.contains("WARN") && first.contains("journald socket unavailable"),
        "the first line says, at warning priority, that the journal socket is missing: {t:?}"
    );
    let info = lines.iter().find(|l| l.contains(" INFO ")).unwrap_or_else(|| panic!("no INFO line: {t:?}"));
    assert!(info.starts_with("<5>"), "INFO is notice (5): {info:?}");
    for l in lines.iter().filter(|l| l.starts_with('<')) {
        assert!(!has_timestamp(l), "journald stamps each line itself; this one has its own: {l:?}");
    }
}

/// One journal entry in journald's native protocol: `KEY=VALUE\n`, or
/// `KEY\n`, a 64-bit little-endian length, the value and `\n`.
fn parse_entry(mut b: &[u8]) -> Vec<(String, String)> {
    let mut fields = Vec::new();
    while !b.is_empty() {
        let nl = b.iter().position(|&c| c == b'\n').expect("a field ends in a newline");
        let head = &b[..nl];
        if let Some(eq) = head.iter().position(|&c| c == b'=') {
            fields.push((text(&head[..eq]), text(&head[eq + 1..])));
            b = &b[nl + 1..];
        } else {
            let rest = &b[nl + 1..];
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            fields.push((text(head), text(&rest[8..8 + len])));
            assert_eq!(rest[8 + len], b'\n', "a binary field ends in a newline");
            b = &rest[8 + len + 1..];
        }
    }
    fields
}

fn field<'a>(entry: &'a [(String, String)], key: &str) -> Option<&'a str> {
    entry.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
}

fn sigterm(child: &Child) {
    // SAFETY: kill on our own child's pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
}

#[test]
fn under_the_journal_entries_go_to_journald_with_priorities_and_fields() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (db, socket) = (d.join("station.db"), d.join("station.sock"));
    std::fs::write(
        d.join("station.toml"),
        format!(
            "[capture]\ndir = {:?}\n[store]\ndatabase = {:?}\nresults_dir = {:?}\n[control]\nsocket = {:?}\n",
            d.join("captures"),
            db,
            d.join("results"),
            socket
        ),
    )
    .unwrap();
    // A run a crash left `running`: the daemon marks it interrupted at start, with a warning.
    let cut_off = Store::open(&db)
        .unwrap()
        .begin(&NewRun {
            model: "RLG-IMU".into(),
            serial_number: "SN-JOURNAL".into(),
            stage: "gyro".into(),
            mode: "table".into(),
            config_toml: String::new(),
            config_digest: String::new(),
            capture_path: None,
            operator: None,
        })
        .unwrap();

    let journald_dir = d.join("journal");
    std::fs::create_dir(&journald_dir).unwrap();
    let journald = UnixDatagram::bind(journald_dir.join("socket")).unwrap();
    journald.set_read_timeout(Some(Duration::from_millis(200))).unwrap();

    let mut cmd = station(d);
    cmd.args(["daemon", "--config", "station.toml"]);
    let mut cmd = with_private_run(cmd, Some(&journald_dir));
    let (read, write) = pipe();
    cmd.env("JOURNAL_STREAM", journal_stream_of(&write)).stderr(Stdio::from(write));
    let mut daemon = cmd.spawn().unwrap();
    drop(cmd);
    let stderr = std::thread::spawn(move || {
        let mut b = Vec::new();
        BufReader::new(read).read_to_end(&mut b).unwrap();
        b
    });

    let mut entries = Vec::new();
    let t0 = Instant::now();
    let mut buf = vec![0u8; 1 << 16];
    while !entries.iter().any(|e: &Vec<(String, String)>| field(e, "MESSAGE") == Some("station daemon ready")) {
        if t0.elapsed() > Duration::from_secs(60) || daemon.try_wait().unwrap().is_some() {
            sigterm(&daemon);
            let status = daemon.wait().unwrap();
            panic!(
                "no \"station daemon ready\" entry ({status}); entries {entries:?}; stderr {:?}",
                text(&stderr.join().unwrap())
            );
        }
        match journald.recv(&mut buf) {
            Ok(0) => {} // the layer's check that journald listens
            Ok(n) => entries.push(parse_entry(&buf[..n])),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => panic!("fake journald: {e}"),
        }
    }
    sigterm(&daemon);
    let status = daemon.wait().unwrap();
    let err = stderr.join().unwrap();
    assert!(status.success(), "the daemon stops cleanly on SIGTERM: {status}; stderr {:?}", text(&err));

    for e in &entries {
        assert_eq!(field(e, "SYSLOG_IDENTIFIER"), Some("station"), "{e:?}");
        assert!(field(e, "PRIORITY").is_some() && field(e, "TARGET").is_some(), "{e:?}");
        assert!(!field(e, "MESSAGE").unwrap_or_default().contains('\x1b'), "ANSI in the journal: {e:?}");
    }
    let ready = entries.iter().find(|e| field(e, "MESSAGE") == Some("station daemon ready")).unwrap();
    assert_eq!(field(ready, "PRIORITY"), Some("5"), "INFO is notice (5): {ready:?}");
    assert_eq!(field(ready, "STATION_SOCKET"), Some(socket.to_str().unwrap()), "the event's field: {ready:?}");
    let warned = entries
        .iter()
        .find(|e| field(e, "MESSAGE").is_some_and(|m| m.contains("cut off")) && field(e, "STATION_RUN").is_some())
        .unwrap_or_else(|| panic!("no warning for the cut-off run: {entries:?}"));
    assert_eq!(field(warned, "PRIORITY"), Some("4"), "WARN is warning (4): {warned:?}");
    assert_eq!(field(warned, "STATION_RUN"), Some(cut_off.to_string().as_str()), "{warned:?}");

    // Nothing of the log went to stderr besides.
    let t = text(&err);
    assert!(!err.contains(&ESC), "ANSI on the journal stream: {t:?}");
    assert!(!t.contains("daemon ready") && !t.contains("cut off"), "logged to stderr as well: {t:?}");
}
