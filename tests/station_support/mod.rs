//! One whole run through the station, as the daemon does it, for the tests
//! that only need its outcome.
// Each test binary that includes this module uses part of it.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;

use station::config::Config;
use station::control::{Hub, RunResult, Stage};
use station::daemon::{JobSpec, Station};
use station::result::UnitIdent;
use tokio_util::sync::CancellationToken;

/// Everything the run writes goes under `dir`.
pub fn in_dir(mut cfg: Config, dir: &Path) -> Config {
    cfg.capture.dir = dir.join("captures");
    cfg.store.database = dir.join("station.db");
    cfg.store.results_dir = dir.join("results");
    cfg.control.socket = dir.join("station.sock");
    cfg
}

/// A stage-2 run of unit `serial` on `cfg`; panics if it outlasts `limit`.
pub fn run_job(cfg: Config, serial: &str, limit: Duration) -> RunResult {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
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
