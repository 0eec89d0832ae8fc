//! Live serving: the simulated IMU as a mock serial device on a pty (ICD
//! frames, paced at `sim.speedup` times real time, the IMU clock in the
//! frames), and the simulated rate table on loopback TCP and on a pty.
//!
//! The IMU follows whatever the table is commanded to do: one world, one
//! clock (the IMU's), shared under a mutex by the IMU thread and the
//! table's connections. When the reader of the IMU pty falls behind, the
//! IMU waits for it (back-pressure) instead of losing samples, and the
//! table's clock waits with it; pacing never bursts to catch up. While
//! nobody has the IMU device open, its frames go nowhere (counted as unread)
//! and time runs on, so the table can be driven before the IMU is read.
//!
//! Plain threads, no tokio: the server is a device, not part of the station.

use std::ffi::CStr;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::config::SimConfig;
use super::faults::{FaultInjector, InjectedFaults};
use super::geometry::TableGeometry;
use super::imu::{ImuNominal, Motion, Pose, SimImu};
use super::table::SimTable;
use super::timeline::OperatorTimelineBuilder;
use super::world::{exp_so3, Site, ARCSEC_RAD};
use crate::imu::frame::encode_sample;
use nalgebra::Vector3;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot create a pty for the {what}: {source}")]
    Pty { what: &'static str, source: std::io::Error },
    #[error("cannot listen for the simulated table on {address}: {source} (is another station sim serving there? choose another table.address or --table-address)")]
    Listen { address: String, source: std::io::Error },
    #[error("cannot make the link {path}: {source}")]
    Link { path: PathBuf, source: std::io::Error },
    #[error("the simulated table has no {0} here (table.kind = \"none\" serves an operator)")]
    NoTable(&'static str),
}

/// What to serve.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub sim: SimConfig,
    pub site: Site,
    pub nominal: ImuNominal,
    pub geometry: TableGeometry,
    /// No table: the IMU rests on a leveled base and an operator turns it
    /// on request ([`SimServer::operator_turn`]).
    pub operator: bool,
    /// Serve the table here (`127.0.0.1:0` picks a free port); `None`: no TCP.
    pub table_address: Option<String>,
    /// Also serve the table on a pty.
    pub table_pty: bool,
    /// A stable symlink to the IMU pty; it is re-pointed when the device
    /// comes back after a simulated disconnect.
    pub imu_link: Option<PathBuf>,
    /// Stop producing samples after this much IMU time.
    pub duration_s: Option<f64>,
}

enum Mover {
    Table(Box<SimTable>),
    Operator(Box<OperatorTimelineBuilder>),
}

struct World {
    imu: SimImu,
    mover: Mover,
    faults: FaultInjector,
    knock: Knock,
    sent_samples: u64,
    unread_samples: u64,
    lost_while_gone: u64,
}

/// The injected knock (`sim.faults.knock_on_move`): which position demands
/// are followed by one, and the knocks in time.
#[derive(Debug, Default)]
struct Knock {
    first: Option<u32>,
    count: u32,
    demands: u32,
    /// The axis (0 inner, 1 outer) whose position, read back once it is in
    /// position, starts the next knock.
    armed: Option<usize>,
    /// The knocks: start and (once the next demand came) end, IMU s.
    spans: Vec<(f64, f64)>,
}

/// A knock starts this long after the station read back the position
/// (in position: the station is about to dwell), and rocks the table top
/// until the next position demand (the re-command), by this much (peak,
/// about East) at this frequency.
const KNOCK_DELAY_S: f64 = 20.0;
const KNOCK_ARCSEC: f64 = 200.0;
const KNOCK_HZ: f64 = 0.5;
/// The rocking grows to its full amplitude over this long.
const KNOCK_RISE_S: f64 = 2.0;

impl Knock {
    fn new(f: &super::config::SimFaultConfig) -> Self {
        Self { first: f.knock_on_move, count: f.knock_moves.unwrap_or(1), ..Default::default() }
    }

    /// A position demand for axis `i` was accepted at IMU time `t_s`: a
    /// knock under way stops (at its next zero crossing), and this demand
    /// may arm the next one.
    fn on_demand(&mut self, i: usize, t_s: f64) {
        for (t0, t1) in &mut self.spans {
            if *t0 <= t_s && t1.is_infinite() {
                let half = 0.5 / KNOCK_HZ;
                *t1 = *t0 + ((t_s - *t0) / half).ceil() * half;
            }
        }
        self.demands += 1;
        if let Some(n) = self.first {
            if self.demands >= n && self.demands - n < self.count {
                self.armed = Some(i);
            }
        }
    }

    /// The position of axis `i` was read at `t_s`: a knock is due if that
    /// axis is armed and in position.
    fn on_read(&mut self, i: usize, table: &SimTable, t_s: f64) {
        if self.armed == Some(i) && table.status_bits(i) & 0b110 == 0b110 {
            self.armed = None;
            self.spans.push((t_s + KNOCK_DELAY_S, f64::INFINITY));
        }
    }

    /// After a batch: forget knocks long over.
    fn update(&mut self, t_s: f64) {
        self.spans.retain(|&(_, t1)| t1 > t_s - 1.0);
    }
}

/// The table's motion with the knocks on top (a rocking of the table top).
struct Knocked<'a> {
    table: &'a SimTable,
    spans: &'a [(f64, f64)],
}

impl Motion for Knocked<'_> {
    fn pose(&self, t_s: f64) -> Pose {
        let mut p = self.table.pose(t_s);
        for &(t0, t1) in self.spans {
            let dt = t_s - t0;
            if dt > 0.0 && t_s < t1 {
                let env = (dt / KNOCK_RISE_S).min(1.0);
                let theta = KNOCK_ARCSEC * ARCSEC_RAD * env * (std::f64::consts::TAU * KNOCK_HZ * dt).sin();
                p.c_m_n = exp_so3(&Vector3::new(theta, 0.0, 0.0)) * p.c_m_n;
            }
        }
        p
    }
}

impl World {
    fn table(&mut self) -> Option<&mut SimTable> {
        match &mut self.mover {
            Mover::Table(t) => Some(t.as_mut()),
            Mover::Operator(_) => None,
        }
    }
}

/// Counters of a running server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ServeStats {
    /// Samples written to the IMU pty.
    pub sent_samples: u64,
    /// Samples produced while nobody had the IMU device open (discarded).
    pub unread_samples: u64,
    pub injected: InjectedFaults,
    /// Samples produced while the device was gone (a `seq` gap for the reader).
    pub lost_while_gone: u64,
    pub imu_time_us: u64,
}

/// A running mock IMU and table. Dropping it (or [`SimServer::shutdown`]) stops everything.
pub struct SimServer {
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    imu_path: Arc<Mutex<PathBuf>>,
    imu_link: Option<PathBuf>,
    table_addr: Option<SocketAddr>,
    table_pty: Option<PathBuf>,
}

fn lock(w: &Mutex<World>) -> MutexGuard<'_, World> {
    w.lock().unwrap_or_else(|p| p.into_inner())
}

/// A pty pair in raw mode: (master, slave path). The slave is closed again
/// (its raw settings stay with the pty) so a reader can open it exclusively,
/// and reopen it, like a real port.
fn open_pty(what: &'static str) -> Result<(OwnedFd, PathBuf), ServeError> {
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
fn poll_fd(fd: i32, events: i16, ms: i32) -> bool {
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
enum Written {
    All,
    /// Nobody has the device open: the bytes go nowhere, like a serial line
    /// with no listener.
    NoReader,
    Stopped,
    Failed,
}

/// Write all of `buf` to the non-blocking master, waiting for a slow reader
/// (back-pressure) but not for an absent one.
fn write_all_fd(fd: i32, mut buf: &[u8], stop: &AtomicBool) -> Written {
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

fn relink(link: &Path, target: &Path) -> Result<(), ServeError> {
    let mut tmp = link.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)
        .and_then(|()| std::fs::rename(&tmp, link))
        .map_err(|source| ServeError::Link { path: link.to_path_buf(), source })
}

impl SimServer {
    pub fn start(cfg: ServeConfig) -> Result<Self, ServeError> {
        let imu = SimImu::new(&cfg.sim, cfg.site, cfg.nominal);
        let mover = if cfg.operator {
            Mover::Operator(Box::new(OperatorTimelineBuilder::new(&cfg.sim)))
        } else {
            Mover::Table(Box::new(SimTable::new(cfg.geometry.clone(), &cfg.sim)))
        };
        let faults = FaultInjector::new(&cfg.sim.faults, cfg.nominal.sample_rate_hz, cfg.sim.seed);
        let knock = Knock::new(&cfg.sim.faults);
        let world = Arc::new(Mutex::new(World {
            imu,
            mover,
            faults,
            knock,
            sent_samples: 0,
            unread_samples: 0,
            lost_while_gone: 0,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();

        let (master, path) = open_pty("mock IMU")?;
        if let Some(link) = &cfg.imu_link {
            relink(link, &path)?;
        }
        let imu_path = Arc::new(Mutex::new(path));

        let mut table_addr = None;
        let mut table_pty = None;
        if !cfg.operator {
            if let Some(addr) = &cfg.table_address {
                let listener = TcpListener::bind(addr.as_str())
                    .map_err(|source| ServeError::Listen { address: addr.clone(), source })?;
                table_addr = listener.local_addr().ok();
                let _ = listener.set_nonblocking(true);
                let (w, st) = (world.clone(), stop.clone());
                threads.push(std::thread::spawn(move || serve_tcp(listener, w, st)));
            }
            if cfg.table_pty {
                let (m, p) = open_pty("simulated table")?;
                table_pty = Some(p);
                let (w, st) = (world.clone(), stop.clone());
                threads.push(std::thread::spawn(move || serve_table_pty(m, w, st)));
            }
        }

        let (w, st, ip) = (world.clone(), stop.clone(), imu_path.clone());
        let pace = Pace {
            speedup: cfg.sim.speedup,
            duration_s: cfg.duration_s,
            vanish_at_s: cfg.sim.faults.vanish_at_s,
            vanish_for_s: cfg.sim.faults.vanish_for_s,
            link: cfg.imu_link.clone(),
        };
        threads.push(std::thread::spawn(move || imu_loop(master, w, st, ip, pace)));
        Ok(Self { world, stop, threads, imu_path, imu_link: cfg.imu_link, table_addr, table_pty })
    }

    /// The IMU's serial device: the stable link if one was asked for, else the pty.
    pub fn imu_path(&self) -> PathBuf {
        match &self.imu_link {
            Some(l) => l.clone(),
            None => self.imu_pty_path(),
        }
    }

    /// The current pty of the IMU (changes after a simulated disconnect).
    pub fn imu_pty_path(&self) -> PathBuf {
        self.imu_path.lock().map(|p| p.clone()).unwrap_or_default()
    }

    pub fn table_addr(&self) -> Option<SocketAddr> {
        self.table_addr
    }

    pub fn table_pty_path(&self) -> Option<PathBuf> {
        self.table_pty.clone()
    }

    pub fn stats(&self) -> ServeStats {
        let w = lock(&self.world);
        ServeStats {
            sent_samples: w.sent_samples,
            unread_samples: w.unread_samples,
            injected: w.faults.counts,
            lost_while_gone: w.lost_while_gone,
            imu_time_us: (w.imu.time_s() * 1e6).round() as u64,
        }
    }

    /// The table in-process: one command line, one reply line.
    pub fn table_command(&self, line: &str) -> Result<String, ServeError> {
        if lock(&self.world).table().is_none() {
            return Err(ServeError::NoTable("commands"));
        }
        Ok(reply_to(&self.world, line.as_bytes()))
    }

    /// Operator mode: turn the unit by hand about the vertical, starting
    /// now (IMU time); returns the IMU time when the turn will be done.
    pub fn operator_turn(&self, deg: f64, rate_deg_s: f64) -> Result<f64, ServeError> {
        let mut w = lock(&self.world);
        let now = w.imu.time_s();
        match &mut w.mover {
            Mover::Operator(o) => {
                o.idle_until(now);
                o.turn_vertical(deg, rate_deg_s);
                Ok(o.now_s())
            }
            Mover::Table(_) => Err(ServeError::NoTable("operator")),
        }
    }

    /// Operator mode: put the unit down with body face `up_b` up.
    pub fn operator_reorient(&self, up_b: [f64; 3]) -> Result<f64, ServeError> {
        let mut w = lock(&self.world);
        let now = w.imu.time_s();
        match &mut w.mover {
            Mover::Operator(o) => {
                o.idle_until(now);
                o.reorient(up_b);
                Ok(o.now_s())
            }
            Mover::Table(_) => Err(ServeError::NoTable("operator")),
        }
    }

    /// Mixed mode: a hand re-mount on the table top with body face `up_b`
    /// up (and `inner_b` along the inner axis, or the default rule),
    /// starting now (IMU time); returns the IMU time when it is done.
    pub fn table_remount(&self, up_b: [f64; 3], inner_b: Option<[f64; 3]>) -> Result<f64, ServeError> {
        let mut w = lock(&self.world);
        let now = w.imu.time_s();
        w.table().map(|t| t.remount(up_b, inner_b, now)).ok_or(ServeError::NoTable("re-mount"))
    }

    /// Stop all threads and close the devices.
    pub fn shutdown(mut self) {
        self.stop_all();
    }

    fn stop_all(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(l) = &self.imu_link {
            let _ = std::fs::remove_file(l);
        }
    }
}

impl Drop for SimServer {
    fn drop(&mut self) {
        self.stop_all();
    }
}

struct Pace {
    speedup: f64,
    duration_s: Option<f64>,
    vanish_at_s: Option<f64>,
    vanish_for_s: f64,
    link: Option<PathBuf>,
}

fn imu_loop(
    master: OwnedFd,
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    imu_path: Arc<Mutex<PathBuf>>,
    pace: Pace,
) {
    let mut dev = Some(master);
    let mut vanish_at = pace.vanish_at_s;
    let mut back_at: Option<Instant> = None;
    let (mut origin_wall, mut origin_imu) = (Instant::now(), 0.0);
    let mut buf = Vec::with_capacity(64 * 1024);
    let dt = lock(&world).imu.sample_interval_s();
    while !stop.load(Ordering::Relaxed) {
        // The device comes back.
        if back_at.is_some_and(|t| Instant::now() >= t) {
            match open_pty("mock IMU") {
                Ok((m, p)) => {
                    tracing::info!("mock IMU back on {}", p.display());
                    if let Some(l) = &pace.link {
                        if let Err(e) = relink(l, &p) {
                            tracing::warn!("{e}");
                        }
                    }
                    if let Ok(mut ip) = imu_path.lock() {
                        *ip = p;
                    }
                    dev = Some(m);
                    back_at = None;
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        let target = origin_imu + origin_wall.elapsed().as_secs_f64() * pace.speedup;
        let (now, done) = {
            let w = lock(&world);
            let now = w.imu.time_s();
            (now, pace.duration_s.is_some_and(|d| now >= d))
        };
        if done {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        if now + dt > target {
            std::thread::sleep(Duration::from_secs_f64(((now + dt - target) / pace.speedup).clamp(1e-4, 0.01)));
            continue;
        }
        // Produce up to 10 ms of wall time, and at most 0.25 s of IMU time,
        // worth of samples per lock: the table's clock runs ahead of what a
        // reader has seen by at most that (a station that waits for its data
        // to catch up with the table then waits for little).
        let per_lock = (0.01 * pace.speedup).min(0.25);
        let mut n = (((target - now) / dt) as usize).clamp(1, ((per_lock / dt) as usize).max(1));
        // A batch ends at the end of production and where the device vanishes,
        // so that exactly the samples before those instants are written.
        for end_s in [pace.duration_s, vanish_at].into_iter().flatten() {
            if end_s > now {
                n = n.min(((end_s - now) / dt).round().max(1.0) as usize);
            }
        }
        buf.clear();
        let mut in_buf = 0u64;
        // The wire faults of a batch nobody reads never reach a reader: they are
        // taken back with the batch, so `injected` counts what a reader could see.
        let faults_before = lock(&world).faults.counts;
        {
            let mut guard = lock(&world);
            let World { imu, mover, faults, knock, sent_samples, lost_while_gone, .. } = &mut *guard;
            for _ in 0..n {
                let s = match mover {
                    Mover::Table(t) if knock.spans.is_empty() => imu.step(t.as_ref()),
                    Mover::Table(t) => imu.step(&Knocked { table: t.as_ref(), spans: &knock.spans }),
                    Mover::Operator(o) => imu.step(o.as_ref()),
                };
                if faults.drop_sample() {
                    continue;
                }
                if dev.is_none() {
                    *lost_while_gone += 1;
                    continue;
                }
                faults.emit_frame(&encode_sample(&s), &mut buf);
                *sent_samples += 1;
                in_buf += 1;
            }
            let t = imu.time_s();
            if let Mover::Table(table) = mover {
                table.set_time(t);
                knock.update(t);
            }
        }
        if let Some(m) = &dev {
            if !buf.is_empty() {
                match write_all_fd(m.as_raw_fd(), &buf, &stop) {
                    Written::All => {}
                    Written::NoReader => {
                        let mut w = lock(&world);
                        w.sent_samples -= in_buf;
                        w.unread_samples += in_buf;
                        let counts = &mut w.faults.counts;
                        counts.corrupted_frames = faults_before.corrupted_frames;
                        counts.garbage_bursts = faults_before.garbage_bursts;
                        counts.garbage_bytes = faults_before.garbage_bytes;
                    }
                    Written::Stopped => break,
                    Written::Failed => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        }
        // The device disappears (IMU time), for vanish_for_s of wall time.
        let t_imu = lock(&world).imu.time_s();
        if vanish_at.is_some_and(|v| t_imu >= v) {
            vanish_at = None;
            tracing::info!("mock IMU device vanishes for {} s", pace.vanish_for_s);
            dev = None;
            if let Some(l) = &pace.link {
                let _ = std::fs::remove_file(l);
            }
            back_at = Some(Instant::now() + Duration::from_secs_f64(pace.vanish_for_s));
        }
        // Back-pressure or a slow machine: re-anchor rather than burst.
        let t_now = origin_imu + origin_wall.elapsed().as_secs_f64() * pace.speedup;
        if t_now - t_imu > 0.2 * pace.speedup.max(1.0) {
            origin_wall = Instant::now();
            origin_imu = t_imu;
        }
    }
}

fn serve_tcp(listener: TcpListener, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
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
const MAX_LINE: usize = 1024;

fn reply_to(world: &Mutex<World>, raw: &[u8]) -> String {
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

fn serve_conn(stream: TcpStream, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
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

fn serve_table_pty(master: OwnedFd, world: Arc<Mutex<World>>, stop: Arc<AtomicBool>) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn table() -> SimTable {
        let mut t = SimTable::new(TableGeometry::default(), &SimConfig::default());
        for l in [":INTERLOCK:CLOSE ALL", ":MODE:POS ALL"] {
            assert_eq!(t.handle_line(l), "OK");
        }
        t
    }

    #[test]
    fn a_knock_follows_the_read_back_of_its_demand_and_stops_at_the_next_demand() {
        let faults = super::super::config::SimFaultConfig { knock_on_move: Some(2), ..Default::default() };
        let mut k = Knock::new(&faults);
        let mut t = table();
        // Demand 1: not armed; its read-back starts nothing.
        t.handle_line(":DEM:POS 1,0");
        k.on_demand(0, 0.0);
        k.on_read(0, &t, 0.0);
        assert!(k.spans.is_empty());
        // Demand 2 (outer, a zero move: in position at once) is armed; the
        // read-back in position starts a knock 20 s later.
        t.handle_line(":DEM:POS 2,0");
        k.on_demand(1, 1.0);
        k.on_read(1, &t, 1.5);
        assert_eq!(k.spans, vec![(21.5, f64::INFINITY)]);
        let still = t.pose(30.0).c_m_n;
        let rocked = Knocked { table: &t, spans: &k.spans }.pose(30.25).c_m_n;
        let angle_arcsec = (rocked * still.transpose() - Matrix3::identity()).norm() / ARCSEC_RAD / 2f64.sqrt();
        assert!(angle_arcsec > 100.0 && angle_arcsec <= KNOCK_ARCSEC + 1e-6, "{angle_arcsec}");
        // The next demand stops it at its next zero crossing; not re-armed (one knock).
        k.on_demand(0, 40.2);
        assert_eq!(k.spans, vec![(21.5, 40.5)]);
        assert_eq!(Knocked { table: &t, spans: &k.spans }.pose(42.0).c_m_n, t.pose(42.0).c_m_n);
        k.on_read(0, &t, 41.0);
        assert_eq!(k.spans.len(), 1);
    }
}
