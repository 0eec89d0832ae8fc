//! A throwaway PostgreSQL cluster for the tests: `initdb` into a temporary
//! directory, `pg_ctl` start with no TCP listener and the Unix socket in
//! that directory, stopped and removed on drop. As root (CI) the server runs
//! as `nobody`, since PostgreSQL refuses to run as root. Without the server
//! binaries the test fails saying what to install, never skips.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub struct PgCluster {
    dir: tempfile::TempDir,
    bin: PathBuf,
    /// Where the socket is (`host=` of the connection string).
    pub socket_dir: PathBuf,
    running: bool,
}

/// The directory of `initdb` and `pg_ctl`: PATH, else the Debian layout.
fn server_bin() -> PathBuf {
    if let Some(dir) = std::env::var_os("STATION_PG_BIN") {
        return PathBuf::from(dir);
    }
    let mut candidates: Vec<PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path().join("bin")).collect())
        .unwrap_or_default();
    candidates.sort();
    candidates.reverse();
    if let Some(path) = std::env::var_os("PATH") {
        candidates.extend(std::env::split_paths(&path));
    }
    candidates.into_iter().find(|d| d.join("initdb").is_file() && d.join("pg_ctl").is_file()).unwrap_or_else(|| {
        panic!(
            "the store tests need a PostgreSQL server (initdb, pg_ctl) and found none: \
             install it with `apt-get install -y postgresql` (bash .ci/test does), or set STATION_PG_BIN"
        )
    })
}

fn is_root() -> bool {
    // SAFETY: geteuid has no failure mode.
    unsafe { libc::geteuid() == 0 }
}

const NOBODY: u32 = 65534;

impl PgCluster {
    pub fn start() -> Self {
        let bin = server_bin();
        let dir = tempfile::Builder::new().prefix("station-pg-").tempdir().expect("a temporary directory");
        if is_root() {
            chown_nobody(dir.path());
        }
        let socket_dir = dir.path().to_path_buf();
        let mut c = Self { dir, bin, socket_dir, running: false };
        let data = c.data();
        c.run_server_tool(
            "initdb",
            &["-D", data.to_str().unwrap(), "-U", "station", "-A", "trust", "-E", "UTF8", "--no-sync"],
        );
        c.start_again();
        c
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    /// The connection string for `[store] url`.
    pub fn url(&self) -> String {
        format!("host={} port=5432 user=station dbname=postgres", self.socket_dir.display())
    }

    /// `tool` of the server, as `nobody` when this is root.
    fn server_command(&self, tool: &str) -> Command {
        let exe = self.bin.join(tool);
        if is_root() {
            let mut c = Command::new("setpriv");
            c.args([&format!("--reuid={NOBODY}"), &format!("--regid={NOBODY}"), "--clear-groups", "--"]);
            c.arg(&exe);
            c
        } else {
            Command::new(&exe)
        }
    }

    fn run_server_tool(&self, tool: &str, args: &[&str]) {
        let exe = self.bin.join(tool);
        let mut cmd = self.server_command(tool);
        cmd.args(args).current_dir(self.dir.path());
        let out = cmd.output().unwrap_or_else(|e| panic!("cannot run {}: {e} (setpriv is util-linux)", exe.display()));
        assert!(
            out.status.success(),
            "{tool} {args:?} failed: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Start (or start again after `stop`) and wait until it accepts connections.
    pub fn start_again(&mut self) {
        let data = self.data();
        let log = self.dir.path().join("server.log");
        let opts = format!("-k {} -c listen_addresses='' -c fsync=off -p 5432", self.socket_dir.display());
        self.run_server_tool(
            "pg_ctl",
            &["-D", data.to_str().unwrap(), "-l", log.to_str().unwrap(), "-o", &opts, "-w", "-t", "60", "start"],
        );
        self.running = true;
    }

    /// Stop at once (`immediate`: as a crash or a pulled cable looks).
    pub fn stop(&mut self) {
        let data = self.data();
        self.run_server_tool("pg_ctl", &["-D", data.to_str().unwrap(), "-m", "immediate", "-w", "stop"]);
        self.running = false;
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for PgCluster {
    fn drop(&mut self) {
        if self.running {
            let data = self.data();
            let _ = self
                .server_command("pg_ctl")
                .args(["-D", data.to_str().unwrap(), "-m", "immediate", "-w", "stop"])
                .current_dir(self.dir.path())
                .output();
        }
    }
}

fn chown_nobody(p: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
    // SAFETY: chown on a path this test just created.
    let rc = unsafe { libc::chown(c.as_ptr(), NOBODY, NOBODY) };
    assert_eq!(rc, 0, "chown {} to nobody: {}", p.display(), std::io::Error::last_os_error());
}
