//! What `live_cpu` and `soak` share: the simulated IMU and table in their
//! own process (`station sim serve`), the station in its own (`station run`
//! or `station daemon`), both the real `station` binary; the station's
//! config for them; /proc readings of a process; capture checks; a raw
//! control-socket client (JSON lines read as values, so that new message
//! classes do not break it).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use station_drivers::imu::capture::read_serial_capture;

/// `--key value` pairs and `--flag`s.
pub struct Args(Vec<String>);

impl Args {
    pub fn from_env() -> Self {
        Self(std::env::args().skip(1).collect())
    }

    pub fn value(&self, key: &str) -> Option<&str> {
        let i = self.0.iter().position(|a| a == key)?;
        self.0.get(i + 1).map(String::as_str)
    }

    pub fn num(&self, key: &str, default: f64) -> f64 {
        match self.value(key) {
            None => default,
            Some(v) => v.parse().unwrap_or_else(|_| panic!("{key} wants a number, got {v}")),
        }
    }

    pub fn flag(&self, key: &str) -> bool {
        self.0.iter().any(|a| a == key)
    }
}

/// The `station` binary beside this example (`target/PROFILE/station`),
/// built first so that what is measured is the current source; `--station
/// PATH` uses another.
pub fn station_binary(args: &Args) -> PathBuf {
    if let Some(p) = args.value("--station") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("current_exe");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/PROFILE/examples/NAME").to_path_buf();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut build = Command::new(cargo);
    build.args(["build", "--quiet", "--bin", "station"]);
    if profile_dir.file_name().is_some_and(|n| n == "release") {
        build.arg("--release");
    }
    let ok = build.status().map(|s| s.success()).unwrap_or(false);
    assert!(ok, "cargo build --bin station failed");
    let bin = profile_dir.join("station");
    assert!(bin.exists(), "{} is missing", bin.display());
    bin
}

/// A child process that is stopped (SIGKILL, by its own PID) if still
/// running when dropped.
pub struct Proc {
    pub child: Child,
    pub name: &'static str,
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send `sig` and wait up to `limit` for the exit.
    pub fn stop(&mut self, sig: i32, limit: Duration) -> Option<std::process::ExitStatus> {
        // SAFETY: a signal to our own child, by its PID.
        unsafe { libc::kill(self.child.id() as i32, sig) };
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// `station sim serve` at real time in its own process.
pub struct Sim {
    pub proc: Proc,
    pub imu: PathBuf,
    pub table: String,
    stdout: BufReader<std::process::ChildStdout>,
}

impl Sim {
    pub fn start(bin: &Path, dir: &Path, rate_hz: f64) -> Self {
        let cfg = dir.join("sim.toml");
        std::fs::write(&cfg, format!("[imu]\nsample_rate_hz = {rate_hz}\n[sim]\nspeedup = 1.0\n")).unwrap();
        let mut child = Command::new(bin)
            .args(["sim", "serve", "--config"])
            .arg(&cfg)
            .args(["--table-address", "127.0.0.1:0"])
            .current_dir(dir)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("sim.log")).unwrap())
            .spawn()
            .expect("station sim serve");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let (mut imu, mut table) = (None, None);
        let mut line = String::new();
        while imu.is_none() || table.is_none() {
            line.clear();
            if stdout.read_line(&mut line).unwrap_or(0) == 0 {
                panic!("station sim serve ended early; see {}", dir.join("sim.log").display());
            }
            if let Some(p) = line.trim().strip_prefix("imu: ") {
                imu = Some(PathBuf::from(p));
            } else if let Some(a) = line.trim().strip_prefix("table tcp: ") {
                table = Some(a.to_string());
            }
        }
        Sim { proc: Proc { child, name: "sim" }, imu: imu.unwrap(), table: table.unwrap(), stdout }
    }

    /// Stop it (SIGINT) and return its final counters (`ServeStats` as JSON).
    pub fn stop(mut self) -> Option<serde_json::Value> {
        self.proc.stop(libc::SIGINT, Duration::from_secs(10));
        let mut last = None;
        let mut line = String::new();
        while self.stdout.read_line(&mut line).unwrap_or(0) > 0 {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(line.trim()) {
                last = Some(v);
            }
            line.clear();
        }
        last
    }
}

/// A table-only path (no operator re-mounts: the simulator in another
/// process cannot re-mount the unit): `steps` steps alternating inner 0 deg
/// (Z up) and 90 deg (the x-y diagonal up), each with the lab path's half
/// turns about both axes and 4.5 revolutions each way about the inner axis.
/// About 60 s + 6.5 min per step.
pub fn table_only_path(steps: usize) -> String {
    let turn = |axis: &str, deg: f64, rate: f64| {
        format!("  {{ axis = \"{axis}\", deg = {deg:.1}, rate_deg_s = {rate:.1}, dwell_s = 25.0 }},\n")
    };
    let mut s = String::from("[path]\nname = \"table-only lab steps (live_cpu / soak)\"\nalign_s = 60.0\n");
    for i in 0..steps {
        let inner = if i % 2 == 0 { 0.0 } else { 90.0 };
        s += &format!(
            "[[path.steps]]\nname = \"{}: inner {inner} deg, half turns about both axes, revolutions about the inner\"\n",
            i + 1
        );
        s += &format!("inner_deg = {inner:.1}\nouter_deg = 0.0\nsettle_s = 25.0\nturns = [\n");
        for axis in ["outer", "inner"] {
            for deg in [180.0, 180.0, -180.0, -180.0] {
                s += &turn(axis, deg, 30.0);
            }
        }
        s += &turn("inner", 1620.0, 50.0);
        s += &turn("inner", -1620.0, 50.0);
        s += "]\n";
    }
    s
}

/// The station's config: the IMU on the sim's pty (a serial device), the
/// table over loopback TCP, everything it writes under `dir`.
pub fn write_station_toml(dir: &Path, sim: &Sim, rate_hz: f64, steps: usize) -> PathBuf {
    let d = dir.display();
    let text = format!(
        "[imu]\nsample_rate_hz = {rate_hz}\n\
         [interface]\nkind = \"serial\"\n[interface.serial]\ndevice = \"{}\"\nbaud = 921600\n\
         [table]\nkind = \"tcp\"\naddress = \"{}\"\n\
         [capture]\ndir = \"{d}/captures\"\n\
         [store]\ndatabase = \"{d}/station.db\"\nresults_dir = \"{d}/results\"\n\
         [control]\nsocket = \"{d}/station.sock\"\n\
         {}",
        sim.imu.display(),
        sim.table,
        table_only_path(steps)
    );
    let path = dir.join("station.toml");
    std::fs::write(&path, text).unwrap();
    path
}

pub fn clk_tck() -> f64 {
    // SAFETY: sysconf has no preconditions.
    (unsafe { libc::sysconf(libc::_SC_CLK_TCK) }) as f64
}

/// utime + stime of a /proc stat line (fields 14 and 15), in clock ticks.
fn stat_ticks(stat: &str) -> Option<u64> {
    // The command name (field 2) may hold spaces; fields after it are plain.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// CPU time of the whole process (every thread, also exited ones), seconds.
pub fn cpu_s(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    stat_ticks(&s).unwrap_or(0) as f64 / clk_tck()
}

/// Per thread: (tid, name, CPU seconds, voluntary + involuntary context switches).
pub fn threads(pid: u32) -> Vec<(u32, String, f64, u64)> {
    let mut v = Vec::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return v };
    for e in dir.flatten() {
        let tid: u32 = e.file_name().to_string_lossy().parse().unwrap_or(0);
        let p = e.path();
        let name = std::fs::read_to_string(p.join("comm")).unwrap_or_default().trim().to_string();
        let ticks = stat_ticks(&std::fs::read_to_string(p.join("stat")).unwrap_or_default()).unwrap_or(0);
        let status = std::fs::read_to_string(p.join("status")).unwrap_or_default();
        let cs: u64 = status
            .lines()
            .filter(|l| l.starts_with("voluntary_ctxt_switches") || l.starts_with("nonvoluntary_ctxt_switches"))
            .filter_map(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
            .sum();
        v.push((tid, name, ticks as f64 / clk_tck(), cs));
    }
    v.sort_by_key(|t| t.0);
    v
}

/// A `/proc/PID/status` field in KiB (0 if absent).
fn status_kib(pid: u32, field: &str) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    s.lines().find(|l| l.starts_with(field)).and_then(|l| l.split_whitespace().nth(1)?.parse().ok()).unwrap_or(0)
}

/// Resident set size, KiB.
pub fn rss_kib(pid: u32) -> u64 {
    status_kib(pid, "VmRSS:")
}

/// The anonymous part of the RSS (the heap, stacks), KiB: the rest is the
/// binary's and libraries' pages, which grow as code runs for the first
/// time and are shared and reclaimable.
pub fn rss_anon_kib(pid: u32) -> u64 {
    status_kib(pid, "RssAnon:")
}

/// The 1, 5 and 15 minute load averages.
pub fn loadavg() -> String {
    let s = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
}

pub fn ncpu() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A capture's integrity counters, as `station decode` counts them.
#[derive(Debug, Default, Clone, Copy)]
pub struct CaptureCheck {
    pub bytes: u64,
    pub frames: u64,
    pub lost: u64,
    pub crc_errors: u64,
    pub bytes_skipped: u64,
}

pub fn check_capture(path: &Path) -> CaptureCheck {
    let mut r = read_serial_capture(path).expect("open capture");
    while let Some(s) = r.next_sample().expect("read capture") {
        let _ = s;
    }
    let c = r.counters();
    CaptureCheck {
        bytes: r.bytes_read(),
        frames: c.frames,
        lost: c.lost_samples,
        crc_errors: c.crc_errors,
        bytes_skipped: c.bytes_skipped,
    }
}

/// The serial captures in `dir/captures`, oldest first.
pub fn captures(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("captures"))
        .map(|d| d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "bin")).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// A control-socket connection, JSON lines both ways.
pub struct Ctl {
    reader: BufReader<UnixStream>,
    writer: UnixStream,
    /// A line read so far (a read timeout may end a read mid-line).
    line: Vec<u8>,
}

impl Ctl {
    pub fn connect(socket: &Path) -> std::io::Result<Self> {
        let s = UnixStream::connect(socket)?;
        Ok(Self { writer: s.try_clone()?, reader: BufReader::new(s), line: Vec::new() })
    }

    /// Connect, retrying until `limit` (the daemon is starting).
    pub fn wait_connect(socket: &Path, limit: Duration) -> Self {
        let t0 = Instant::now();
        loop {
            match Self::connect(socket) {
                Ok(c) => return c,
                Err(e) if t0.elapsed() > limit => panic!("control socket {}: {e}", socket.display()),
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        }
    }

    pub fn send(&mut self, line: &str) -> std::io::Result<()> {
        self.writer.write_all(line.as_bytes())?;
        self.writer.write_all(b"\n")
    }

    pub fn set_timeout(&self, t: Option<Duration>) {
        let _ = self.reader.get_ref().set_read_timeout(t);
    }

    /// The next line's length: `Ok(None)` at end of stream, an error on a
    /// timeout (what was read of the line is kept for the next call).
    pub fn next_line(&mut self) -> std::io::Result<Option<usize>> {
        let n = self.reader.read_until(b'\n', &mut self.line)?;
        if n == 0 && self.line.is_empty() {
            return Ok(None);
        }
        let len = self.line.len();
        if self.line.ends_with(b"\n") || n == 0 {
            self.line.clear();
        }
        Ok(Some(len))
    }

    /// The next object; `None` at end of stream or on a timeout.
    pub fn next(&mut self) -> Option<serde_json::Value> {
        loop {
            let n = self.reader.read_until(b'\n', &mut self.line).ok()?;
            if n == 0 {
                return None;
            }
            if self.line.ends_with(b"\n") {
                let v = serde_json::from_slice(&self.line).ok();
                self.line.clear();
                if v.is_some() {
                    return v;
                }
            }
        }
    }

    /// Send a request and return the first `status` or `error` reply
    /// (skipping anything else the station sends first, e.g. a greeting).
    pub fn call(&mut self, line: &str) -> Option<serde_json::Value> {
        self.send(line).ok()?;
        loop {
            let v = self.next()?;
            if matches!(v["class"].as_str(), Some("status") | Some("error")) {
                return Some(v);
            }
        }
    }

    pub fn shutdown(&self) {
        let _ = self.writer.shutdown(std::net::Shutdown::Both);
    }
}

/// `station daemon` on `cfg`, with its socket up.
pub fn start_daemon(bin: &Path, dir: &Path, cfg: &Path) -> Proc {
    let child = Command::new(bin)
        .args(["daemon", "--config"])
        .arg(cfg)
        .current_dir(dir)
        .stdout(std::fs::File::create(dir.join("station.out")).unwrap())
        .stderr(std::fs::File::create(dir.join("station.log")).unwrap())
        .spawn()
        .expect("station daemon");
    let p = Proc { child, name: "station daemon" };
    drop(Ctl::wait_connect(&dir.join("station.sock"), Duration::from_secs(30)));
    p
}

/// Start a stage-2 run on the daemon; its run id.
pub fn start_run(dir: &Path) -> i64 {
    let mut c = Ctl::wait_connect(&dir.join("station.sock"), Duration::from_secs(10));
    c.set_timeout(Some(Duration::from_secs(30)));
    // The status names the last run until the new one has begun: the new
    // id is the first one that differs from it.
    let before = c.call(r#"{"class":"status"}"#).expect("status")["run"].as_i64();
    let reply = c.call(r#"{"class":"start","stage":"gyro"}"#).expect("a reply to start");
    assert_eq!(reply["class"], "status", "start refused: {reply}");
    let t0 = Instant::now();
    let mut st = reply;
    loop {
        if let Some(id) = st["run"].as_i64().filter(|id| Some(*id) != before) {
            return id;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no new run id in {st}");
        std::thread::sleep(Duration::from_millis(100));
        st = c.call(r#"{"class":"status"}"#).expect("status");
    }
}

/// `station run` on `cfg` in the foreground (its progress line to a file).
pub fn start_foreground(bin: &Path, dir: &Path, cfg: &Path) -> Proc {
    let child = Command::new(bin)
        .args(["run", "--yes", "--allow-unobservable", "--config"])
        .arg(cfg)
        .current_dir(dir)
        .stdout(std::fs::File::create(dir.join("station.out")).unwrap())
        .stderr(std::fs::File::create(dir.join("station.log")).unwrap())
        .spawn()
        .expect("station run");
    Proc { child, name: "station run" }
}

/// Wait until the station has written `bytes` of capture (the data flows).
pub fn wait_for_capture(dir: &Path, bytes: u64, limit: Duration) {
    let t0 = Instant::now();
    loop {
        let n: u64 = captures(dir).iter().filter_map(|p| std::fs::metadata(p).ok()).map(|m| m.len()).sum();
        if n >= bytes {
            return;
        }
        assert!(t0.elapsed() < limit, "no capture data after {limit:?}; see {}", dir.join("station.log").display());
        std::thread::sleep(Duration::from_millis(200));
    }
}
