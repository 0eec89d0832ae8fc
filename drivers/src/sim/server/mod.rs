//! Live serving: the simulated IMU as a mock serial device on a pty
//! (docs/icd.md section 1 frames, paced at `sim.speedup` times real time,
//! the IMU clock in the frames), and the simulated rate table on loopback
//! TCP and on a pty.
//!
//! The IMU follows whatever the table is commanded to do: one world, one
//! clock (the IMU's), shared under a mutex by the IMU thread and the
//! table's connections. When the reader of the IMU pty falls behind, the
//! IMU waits for it (back-pressure) instead of losing samples, and the
//! table's clock waits with it; pacing never bursts to catch up. While a
//! table axis turns, the world also waits for the table's host to read its
//! position before the axis has turned 60 deg past the last reading (for
//! at most 5 s of wall time): a host counts revolutions from wrapped
//! readings, and a real table never outruns its host's polls. While
//! nobody has the IMU device open, its frames go nowhere (counted as unread)
//! and time runs on, so the table can be driven before the IMU is read.
//!
//! Plain threads, no tokio: the server is a device, not part of the station.
//!
//! Rooms: `scene` (the world the IMU and the table share, and the knock
//! fault), `pty` (the device plumbing), `imu_feed` (the IMU thread and its
//! pacing), `table_link` (the table on TCP and on a pty); this file starts
//! and stops them.

mod error;
mod imu_feed;
mod pty;
mod scene;
mod table_link;

pub use error::ServeError;
use imu_feed::{imu_loop, Pace};
use pty::{open_pty, relink};
use scene::{lock, Knock, Mover, World};
use table_link::{reply_to, serve_table_pty, serve_tcp};

use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crate::sim::config::SimConfig;
use crate::sim::faults::{FaultInjector, InjectedFaults};
use crate::sim::geometry::TableGeometry;
use crate::sim::imu::{ImuNominal, SimImu};
use crate::sim::table::SimTable;
use crate::sim::timeline::OperatorTimelineBuilder;
use crate::sim::world::Site;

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

    /// The table axes' true angles now (inner, outer), unwrapped, deg: the
    /// simulator's truth, which no host reads over the wire.
    pub fn table_angles_deg(&self) -> Result<(f64, f64), ServeError> {
        let mut w = lock(&self.world);
        let t = w.table().ok_or(ServeError::NoTable("angles"))?;
        Ok(t.angles_deg(t.now_s()))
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

    /// Operator mode: put the unit down with body face `up_b` up (and
    /// `mark_b` toward the base's mark, when the prompt names one).
    pub fn operator_reorient(&self, up_b: [f64; 3], mark_b: Option<[f64; 3]>) -> Result<f64, ServeError> {
        let mut w = lock(&self.world);
        let now = w.imu.time_s();
        match &mut w.mover {
            Mover::Operator(o) => {
                o.idle_until(now);
                o.reorient(up_b, mark_b);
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
