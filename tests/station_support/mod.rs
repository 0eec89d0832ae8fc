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

/// How long a dropped test runtime waits for its blocking tasks (a final
/// pass still computing when a test fails) before leaving them behind.
pub const RUNTIME_SHUTDOWN_LIMIT: Duration = Duration::from_secs(5);

/// The tests' runtime: two worker threads, as the daemon has. Dropped, it
/// waits at most [`RUNTIME_SHUTDOWN_LIMIT`] for its blocking tasks: a plain
/// `Runtime` waits for them without end, so a test that failed (a panic
/// inside `block_on`) while a final pass or a blocking read was still going
/// hung instead of reporting its failure.
pub struct TestRuntime(Option<tokio::runtime::Runtime>);

impl std::ops::Deref for TestRuntime {
    type Target = tokio::runtime::Runtime;
    fn deref(&self) -> &Self::Target {
        self.0.as_ref().expect("the runtime lives until dropped")
    }
}

impl Drop for TestRuntime {
    fn drop(&mut self) {
        if let Some(rt) = self.0.take() {
            rt.shutdown_timeout(RUNTIME_SHUTDOWN_LIMIT);
        }
    }
}

pub fn rt() -> TestRuntime {
    TestRuntime(Some(tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()))
}

/// Wait up to `limit` for `child` to exit; past it, kill it (by its own
/// PID) and panic naming `what`: a test never waits on a process without end.
pub fn wait_child(child: &mut std::process::Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let st = child.wait();
            panic!("{what} did not exit within {limit:?}: killed ({st:?})");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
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
            mark_axis: None,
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

/// A stage-2 run of unit `serial` on `cfg`; panics if it outlasts `limit`
/// (the run cancelled first, the status it had reached in the message, and
/// the runtime left within [`RUNTIME_SHUTDOWN_LIMIT`]).
pub fn run_job(cfg: Config, serial: &str, limit: Duration) -> RunResult {
    let rt = rt();
    let unit = UnitIdent { model: "RLG-IMU".into(), serial_number: serial.into() };
    let (hub, _cmds) = Hub::new();
    let outcome = rt.block_on(async {
        let station = Station::open(cfg, hub.clone()).unwrap();
        let (abort, stop) = (CancellationToken::new(), CancellationToken::new());
        let run = station.run_job(
            JobSpec { stage: Stage::Gyro, mode: None, unit, operator: None },
            abort.clone(),
            stop.clone(),
        );
        let r = tokio::time::timeout(limit, run).await;
        if r.is_err() {
            abort.cancel();
            stop.cancel();
        }
        r
    });
    match outcome {
        Ok(rr) => rr,
        Err(_) => {
            let status = hub.status();
            drop(rt);
            panic!("the run did not end within {limit:?}; its status then: {status:?}")
        }
    }
}
