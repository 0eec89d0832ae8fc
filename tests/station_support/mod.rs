//! The station as the tests start it: a config with everything under one
//! directory and the short table path, one whole run as the daemon does it
//! (for the tests that only need its outcome), the daemon serving its
//! control socket, and the simulated devices started outside the station.
// Each test binary that includes this module uses part of it.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;

use station::config::Config;
use station::control::client::Client;
use station::control::{Hub, RunResult, Stage};
use station::daemon::{JobSpec, Station};
use station::path::{PathConfig, Step, Turn, TurnAxis};
use station::result::UnitIdent;
use station_drivers::sim::server::ServeConfig;
use tokio_util::sync::CancellationToken;

/// The tests' runtime: two worker threads, as the daemon has.
pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

/// Everything the run writes goes under `dir`.
pub fn in_dir(mut cfg: Config, dir: &Path) -> Config {
    cfg.capture.dir = dir.join("captures");
    cfg.store.database = dir.join("station.db");
    cfg.store.results_dir = dir.join("results");
    cfg.control.socket = dir.join("station.sock");
    cfg
}

/// A short table path: alignment, then half turns and a full turn (a few
/// seconds a run at 100x).
pub fn short_table_path() -> PathConfig {
    let turn = |axis, deg| Turn { axis, deg, rate_deg_s: 30.0, dwell_s: 10.0 };
    PathConfig {
        name: "short test path".into(),
        align_s: 60.0,
        steps: vec![Step {
            name: "1: half turns about the vertical".into(),
            inner_deg: Some(0.0),
            outer_deg: Some(0.0),
            up: None,
            inner_axis: None,
            settle_s: 5.0,
            turns: vec![turn(TurnAxis::Outer, 180.0), turn(TurnAxis::Outer, -180.0), turn(TurnAxis::Inner, 360.0)],
        }],
    }
}

/// The default station under `dir` on the short table path at 100x, an IMU
/// outage of 10 s tolerated.
pub fn short_config(dir: &Path) -> Config {
    let mut cfg = in_dir(Config::default(), dir);
    cfg.sim.speedup = 100.0;
    cfg.control.imu_lost_timeout_s = 10.0;
    cfg.path = short_table_path();
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

/// The daemon (`station::daemon::serve`) started on `rt`, and a client
/// connected to its control socket once it listens (within 5 s).
pub struct Daemon {
    pub shutdown: CancellationToken,
    pub task: tokio::task::JoinHandle<Result<(), station::daemon::DaemonError>>,
    pub ctl: Client,
}

pub fn start_daemon(rt: &tokio::runtime::Runtime, cfg: &Config) -> Daemon {
    let shutdown = CancellationToken::new();
    let task = rt.spawn(station::daemon::serve(cfg.clone(), shutdown.clone()));
    let mut tries = 0;
    let ctl = loop {
        match Client::connect(&cfg.control.socket) {
            Ok(c) => break c,
            Err(_) if tries < 100 => {
                tries += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("{e}"),
        }
    };
    Daemon { shutdown, task, ctl }
}

/// The simulated devices for `cfg` as a test starts them outside the
/// station: the IMU on a pty, the table on loopback TCP (any port), no
/// table pty, no operator.
pub fn external_serve_config(cfg: &Config) -> ServeConfig {
    ServeConfig { operator: false, table_pty: false, ..station::simrun::serve_config(cfg, Some("127.0.0.1:0".into())) }
}

/// A stage-2 run of unit `serial` on `cfg`; panics if it outlasts `limit`.
pub fn run_job(cfg: Config, serial: &str, limit: Duration) -> RunResult {
    let rt = rt();
    let unit = UnitIdent { model: "RLG-IMU".into(), serial_number: serial.into() };
    rt.block_on(async move {
        let (hub, _cmds) = Hub::new();
        let station = Station::open(cfg, hub).unwrap();
        let run = station.run_job(
            JobSpec { stage: Stage::Gyro, mode: None, unit, operator: None },
            CancellationToken::new(),
            CancellationToken::new(),
        );
        tokio::time::timeout(limit, run).await.expect("the run hangs")
    })
}
