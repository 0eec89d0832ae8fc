//! Several simulated stations on one shared PostgreSQL store (a throwaway
//! cluster, `pg_support`), through the station's own machinery
//! (`Station::run_job`: the simulated IMU on a pty, the table on loopback
//! TCP): two stations calibrating at the same time, stage 1 on one station
//! and stage 2 on another, and the server stopped in the middle of a run.

mod pg_support;
mod station_support;

use std::path::Path;
use std::time::Duration;

use pg_support::PgCluster;
use station::config::{Config, StoreKind};
use station::control::{Hub, Message, RunResult, Stage};
use station::daemon::{JobSpec, Station};
use station::result::{CalibrationResult, UnitIdent};
use station::store::{self, RunStatus};
use tokio_util::sync::CancellationToken;

/// A station of the fleet with a short table path (a few seconds a run).
fn station_config(dir: &Path, name: &str, url: &str) -> Config {
    let mut cfg = station_support::short_config(&dir.join(name));
    cfg.station.name = Some(name.into());
    cfg.store.kind = StoreKind::Postgres;
    cfg.store.url = url.into();
    cfg.store.retry_interval_s = 0.2;
    cfg.store.connect_timeout_s = 1.0;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

async fn calibrate(station: &Station, stage: Stage, serial: &str) -> RunResult {
    let spec = JobSpec {
        stage,
        mode: None,
        unit: UnitIdent { model: "RLG-IMU".into(), serial_number: serial.into() },
        operator: None,
    };
    let job = station.run_job(spec, CancellationToken::new(), CancellationToken::new());
    tokio::time::timeout(Duration::from_secs(300), job).await.expect("the run hangs")
}

fn result_of(rr: &RunResult) -> &CalibrationResult {
    rr.result.as_deref().unwrap_or_else(|| panic!("run {} has no result: {:?} {:?}", rr.run, rr.status, rr.reason))
}

#[test]
fn two_stations_calibrate_into_one_database_at_once() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let a = station_config(dir.path(), "lab-a", &server.url());
    let b = station_config(dir.path(), "lab-b", &server.url());
    let (ra, rb) = station_support::rt().block_on(async {
        let sa = Station::open(a.clone(), Hub::new().0).unwrap();
        let sb = Station::open(b.clone(), Hub::new().0).unwrap();
        let one =
            async { vec![calibrate(&sa, Stage::Gyro, "SN-A1").await, calibrate(&sa, Stage::Gyro, "SN-A2").await] };
        let two =
            async { vec![calibrate(&sb, Stage::Gyro, "SN-B1").await, calibrate(&sb, Stage::Gyro, "SN-B2").await] };
        let (ra, rb) = tokio::join!(one, two);
        for s in [&sa, &sb] {
            s.store.lock().unwrap().flush().unwrap();
        }
        (ra, rb)
    });
    let fleet = store::open_history(&a).unwrap();
    let runs = fleet.list().unwrap();
    assert_eq!(runs.len(), 4, "{runs:?}");
    for (rr, station) in ra.iter().map(|r| (r, "lab-a")).chain(rb.iter().map(|r| (r, "lab-b"))) {
        assert_eq!(rr.status, "completed", "{:?}", rr.reason);
        let rec = fleet.get(rr.run).unwrap();
        assert_eq!(rec.summary.station, station);
        assert_eq!(rec.status(), RunStatus::Completed);
        let stored: CalibrationResult = serde_json::from_value(rec.result.clone().unwrap()).unwrap();
        assert_eq!(stored.imu.serial_number, result_of(rr).imu.serial_number);
        // The capture stays on the station; its size and digest are in the store.
        let capture = rec.capture_path.clone().unwrap();
        let (size, sha) = store::file_digest(&capture).unwrap();
        assert_eq!(rec.capture_size, Some(size as i64));
        assert_eq!(rec.capture_sha256.as_deref(), Some(sha.as_str()));
    }
    let mut ids: Vec<i64> = runs.iter().map(|r| r.id).collect();
    ids.dedup();
    assert_eq!(ids.len(), 4, "run ids unique across stations");

    // The short path leaves parameters unobservable: no compensation leaves
    // the store from it, and the refusal names the run and its station.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["results", "export", "--serial", "SN-A2", "--format", "comp", "--config"])
        .arg(write_config(dir.path(), &b))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("run {} (lab-a)", ra[1].run)) && err.contains("unobservable"), "{err}");
    let listed = std::process::Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["results", "list", "--json", "--config"])
        .arg(write_config(dir.path(), &b))
        .output()
        .unwrap();
    assert!(listed.status.success(), "{}", String::from_utf8_lossy(&listed.stderr));
    let v: serde_json::Value = serde_json::from_slice(&listed.stdout).unwrap();
    let stations: Vec<&str> = v.as_array().unwrap().iter().map(|r| r["station"].as_str().unwrap()).collect();
    assert_eq!(stations.iter().filter(|s| **s == "lab-a").count(), 2, "{stations:?}");
    assert_eq!(stations.iter().filter(|s| **s == "lab-b").count(), 2, "{stations:?}");
}

fn write_config(dir: &Path, cfg: &Config) -> std::path::PathBuf {
    let p = dir.join(format!("{}.toml", cfg.station.name.as_deref().unwrap()));
    std::fs::write(&p, cfg.to_toml()).unwrap();
    p
}

#[test]
fn stage_2_on_station_b_applies_the_stage_1_record_of_station_a() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let mut a = station_config(dir.path(), "lab-a", &server.url());
    a.sim.speedup = 400.0;
    let b = station_config(dir.path(), "lab-b", &server.url());
    let (s1, s2) = station_support::rt().block_on(async {
        let sa = Station::open(a.clone(), Hub::new().0).unwrap();
        let s1 = calibrate(&sa, Stage::Accel, "SN-X").await;
        sa.store.lock().unwrap().flush().unwrap();
        let sb = Station::open(b.clone(), Hub::new().0).unwrap();
        (s1, calibrate(&sb, Stage::Gyro, "SN-X").await)
    });
    assert_eq!(s1.status, "completed", "{:?}", s1.reason);
    let record = &result_of(&s1).run["stage1_record"];
    assert!(record["id"].is_string(), "{record}");
    assert_eq!(s2.status, "completed", "{:?}", s2.reason);
    let applied = &result_of(&s2).run["stage1_applied"];
    assert_eq!(applied["id"], record["id"], "B applied A's record: {applied}");
    assert!(applied["path"].as_str().unwrap().starts_with("store:lab-a/SN-X/"), "{applied}");
    // B's own disk has no stage-1 record of the unit.
    assert!(!b.store.results_dir.join("stage1").join("SN-X").exists());
}

#[test]
fn the_server_stopped_during_a_run_gets_it_once_when_back() {
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = station_config(dir.path(), "lab-a", &server.url());
    let rt = station_support::rt();
    let (hub, _cmds) = Hub::new();
    let station = Station::open(cfg.clone(), hub.clone()).unwrap();
    let mut rx = hub.subscribe();
    let rr = rt.block_on(async {
        let run = calibrate(&station, Stage::Gyro, "SN-Q");
        tokio::pin!(run);
        // Stop the server once the run is under way.
        loop {
            tokio::select! {
                m = rx.recv() => if let Ok(Message::Progress(_)) = m { break },
                _ = &mut run => panic!("the run ended before any progress"),
            }
        }
        tokio::task::block_in_place(|| server.stop());
        run.await
    });
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    // The certificate says it; so does `status`.
    let queued = &result_of(&rr).run["store_queued"];
    assert!(queued["queued"].as_u64().unwrap() >= 1, "{queued}");
    let health = station.store_health();
    assert!(health.queued >= 2 && health.server_error.is_some(), "{health:?}");
    station.refresh_store_status();
    assert_eq!(hub.status().store.as_ref(), Some(&health));

    server.start_again();
    let t0 = std::time::Instant::now();
    while station.store_health().queued > 0 {
        assert!(t0.elapsed() < Duration::from_secs(60), "not delivered: {:?}", station.store_health());
        std::thread::sleep(Duration::from_millis(20));
    }
    let fleet = store::open_history(&cfg).unwrap();
    let runs = fleet.list().unwrap();
    assert_eq!(runs.len(), 1, "the run arrives once: {runs:?}");
    let rec = fleet.get(rr.run).unwrap();
    assert_eq!(rec.status(), RunStatus::Completed, "the entries arrived in order (the last one wins)");
    assert!(rec.capture_sha256.is_some());
    let local = station::store::Store::open(&cfg.store.database).unwrap().get(rr.run).unwrap();
    assert_eq!(rec.result, local.result, "the server has what the station has");
    assert_eq!(rec.summary.ended, local.summary.ended);
}
