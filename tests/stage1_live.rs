//! Stage 1 live, through the station's own machinery (`Station::run_job`,
//! the path executor, the ICD section 6 table client talking to the
//! simulated table on loopback TCP, the IMU read from the simulator's pty,
//! the raw capture): each position commanded, confirmed in position, read
//! back, dwelt at and judged from the data; a disturbed dwell re-measured;
//! a persistent disturbance refused with the position named.

mod station_support;

use std::path::{Path, PathBuf};
use std::time::Duration;

use station::config::Config;
use station::control::client::Client;
use station::control::{Hub, Message, Request, RunResult, Stage, StartRequest};
use station::daemon::{JobSpec, Station};
use station::result::{AccelStage1Result, CalibrationResult, UnitIdent};
use station::stage1::{self, store};
use station_drivers::imu::capture::CaptureMeta;
use tokio_util::sync::CancellationToken;

const SERIAL: &str = "SN-S1";

fn config(dir: &Path) -> Config {
    let mut cfg = Config::default();
    cfg.sim.accel = station_drivers::sim::SimAccelConfig::stage1_example();
    // 24 positions of 60 s: about 1850 s of IMU time, a few seconds here.
    cfg.sim.speedup = 400.0;
    cfg.control.imu_lost_timeout_s = 10.0;
    let cfg = station_support::in_dir(cfg, dir);
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

fn run(cfg: &Config) -> (RunResult, Vec<Message>) {
    let rt = station_support::rt();
    rt.block_on(async {
        let (hub, _cmds) = Hub::new();
        let mut rx = hub.subscribe();
        let station = Station::open(cfg.clone(), hub.clone()).unwrap();
        let spec = JobSpec {
            stage: Stage::Accel,
            mode: None,
            unit: UnitIdent { model: cfg.imu.model.clone(), serial_number: SERIAL.into() },
            operator: None,
        };
        let job = station.run_job(spec, CancellationToken::new(), CancellationToken::new());
        let rr = tokio::time::timeout(Duration::from_secs(300), job).await.expect("the stage-1 run hangs");
        let mut seen = Vec::new();
        while let Ok(m) = rx.try_recv() {
            seen.push(m);
        }
        (rr, seen)
    })
}

/// The bounds, each also within 3 sigma, against the simulated unit's truth.
fn assert_within_bounds(est: &AccelStage1Result, cfg: &Config) {
    let truth = &cfg.sim.accel;
    for k in 0..3 {
        let e = est.bias_m_s2[k] - truth.bias_m_s2[k];
        assert!(e.abs() < 2e-5 && e.abs() < 3.0 * est.bias_sigma_m_s2[k], "bias {k}: err {e:e}");
        let e = est.scale_factor_ppm[k] - truth.scale_factor_ppm[k];
        assert!(e.abs() < 5.0 && e.abs() < 3.0 * est.scale_factor_sigma_ppm[k], "sf {k}: err {e}");
    }
    let (m, ms, mt) = (
        est.misalignment_arcsec.to_array(),
        est.misalignment_sigma_arcsec.to_array(),
        truth.misalignment_arcsec.full_array(),
    );
    for k in 0..6 {
        let e = m[k] - mt[k];
        assert!(e.abs() < 3.0 && e.abs() < 3.0 * ms[k], "mis {k}: err {e}");
    }
}

fn sidecar_positions(capture: &Path) -> Vec<stage1::Stage1Position> {
    let meta = CaptureMeta::load_for(capture).unwrap().expect("a sidecar");
    stage1::positions_from_sidecar(&meta.extra).unwrap()
}

fn completed(rr: &RunResult) -> (CalibrationResult, PathBuf) {
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let r = rr.result.as_deref().cloned().expect("a result");
    (r, PathBuf::from(rr.capture_path.as_deref().unwrap()))
}

#[test]
fn live_stage1_on_the_simulated_table_is_within_bounds_and_replays_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let (rr, seen) = run(&cfg);
    let (result, capture) = completed(&rr);
    let est = result.accel_stage1.clone().expect("accel_stage1");
    assert_eq!(result.run["positions_used"], 24);
    assert_eq!(result.run["gyro_valid_samples"], 0, "gyros are off in stage 1");
    assert_eq!(result.run["stage"], "accel");
    assert!(result.run["executor"].get("remeasured").is_none(), "{}", result.run["executor"]);
    assert_within_bounds(&est, &cfg);
    assert!(seen.iter().any(|m| matches!(m, Message::Progress(p) if p.activity.contains("P24: dwell"))));

    // The recording carries the table-reported attitudes: the read-back
    // angles of each commanded position, and the attitude they imply.
    let positions = sidecar_positions(&capture);
    let nominal = stage1::nominal_attitudes(&cfg.stage1, &cfg.table);
    assert_eq!(positions.len(), 24);
    for ((p, spec), c) in positions.iter().zip(&cfg.stage1.positions).zip(&nominal) {
        assert_eq!(p.inner_deg, Some(spec.inner_deg.rem_euclid(360.0)), "{}", p.label);
        assert_eq!(p.outer_deg, Some(spec.outer_deg.rem_euclid(360.0)), "{}", p.label);
        assert!((p.c_b_n() - c).norm() < 1e-9, "{}", p.label);
        assert!((p.t_end_s - p.t_start_s - cfg.stage1.dwell_s).abs() < 1e-9);
    }

    // Stored for the unit, and `station replay --stage accel` on the recording
    // gives the same numbers, bit for bit.
    let rec = store::newest(&cfg.store.results_dir, SERIAL).unwrap().expect("a stored record");
    assert_eq!(rec.params(), &est);
    let (_, replayed) = station::cli::stage1::replay_accel(&cfg, &capture).unwrap();
    assert_eq!(replayed.accel_stage1.as_ref(), Some(&est));
}

#[test]
fn a_knock_in_one_dwell_is_re_measured_and_the_result_holds() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    // The 8th position demand is P04's outer axis (inner, then outer, per
    // position): the table top rocks from 20 s into that dwell.
    cfg.sim.faults.knock_on_move = Some(8);
    // Slower than the others: the knock comes 20 s of IMU time after the
    // table is read back, which must leave the station time (wall) to start
    // its dwell also on a loaded machine.
    cfg.sim.speedup = 200.0;
    let (rr, seen) = run(&cfg);
    let (result, capture) = completed(&rr);
    let remeasured = result.run["executor"]["remeasured"].as_array().expect("a re-measurement");
    assert_eq!(remeasured.len(), 1, "{remeasured:?}");
    assert_eq!(remeasured[0]["position"], "P04");
    assert!(remeasured[0]["reason"].as_str().unwrap().contains("moved during the dwell"), "{remeasured:?}");
    assert!(seen.iter().any(
        |m| matches!(m, Message::Warning(e) if e.message.contains("P04") && e.message.contains("measuring it again"))
    ));
    // Both dwells are in the recording; the disturbed one is not used.
    let labels: Vec<String> = sidecar_positions(&capture).into_iter().map(|p| p.label).collect();
    assert_eq!(labels.len(), 25);
    assert_eq!(&labels[3..5], ["P04", "P04r1"]);
    let reports = result.run["positions"].as_array().unwrap();
    let used = |l: &str| reports.iter().find(|p| p["label"] == l).unwrap()["used"].as_bool().unwrap();
    assert!(!used("P04") && used("P04r1"));
    assert_eq!(result.run["positions_used"], 24);
    assert_within_bounds(result.accel_stage1.as_ref().unwrap(), &cfg);
}

#[test]
fn a_persistent_disturbance_is_refused_with_the_position_named_and_the_capture_kept() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.sim.faults.knock_on_move = Some(8);
    cfg.sim.faults.knock_moves = Some(1000);
    cfg.sim.speedup = 100.0;
    let (rr, _) = run(&cfg);
    assert_eq!(rr.status, "failed");
    let why = rr.reason.as_deref().unwrap();
    assert!(
        why.contains("stage-1 position P04 (inner 270 deg, outer 0 deg) is still bad after 2 re-measurement(s)")
            && why.contains("moved during the dwell")
            && why.contains("bolted down"),
        "{why}"
    );
    assert!(store::newest(&cfg.store.results_dir, SERIAL).unwrap().is_none(), "nothing stored");
    // What was measured is kept, and its replay refuses P04 by name too.
    let capture = PathBuf::from(rr.capture_path.as_deref().unwrap());
    let labels: Vec<String> = sidecar_positions(&capture).into_iter().map(|p| p.label).collect();
    assert_eq!(labels, ["P01", "P02", "P03", "P04", "P04r1", "P04r2"]);
}

#[test]
fn ctl_start_stage_accel_runs_stage1_in_the_daemon_with_the_re_mount_confirmed_over_the_socket() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    // The re-mount prompt is confirmed by the client below, as an operator would.
    cfg.control.auto_confirm = Some(false);
    let socket = cfg.control.socket.clone();
    let rt = station_support::rt();
    let station_support::Daemon { shutdown, task: daemon, mut ctl } = station_support::start_daemon(&rt, &cfg);
    let mut watch = Client::connect(&socket).unwrap();
    watch.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    assert!(matches!(watch.call(&Request::Watch).unwrap(), Message::Status(_)));
    let unit = station::control::UnitRequest { model: None, serial_number: Some(SERIAL.into()) };
    let start = Request::Start(StartRequest { unit: Some(unit), stage: Stage::Accel, mode: None, operator: None });
    match ctl.call(&start).unwrap() {
        Message::Status(s) => assert!(s.run.is_some() || s.state != station::control::State::Idle),
        m => panic!("{m:?}"),
    }
    let mut prompts = Vec::new();
    let result = loop {
        match watch.recv().unwrap() {
            Message::Prompt(p) => {
                prompts.push(p.text.clone());
                assert!(matches!(ctl.call(&Request::Confirm).unwrap(), Message::Status(_)));
            }
            Message::Result(r) => break r,
            _ => {}
        }
    };
    assert_eq!(result.status, "completed", "{:?}", result.reason);
    assert_eq!(prompts.len(), 1, "{prompts:?}");
    assert!(prompts[0].contains("re-mount the unit with its +Y face up"), "{prompts:?}");
    let r = result.result.expect("a result");
    assert_eq!(r.run["positions_used"], 24);
    assert_within_bounds(r.accel_stage1.as_ref().unwrap(), &cfg);
    let rec = store::newest(&cfg.store.results_dir, SERIAL).unwrap().expect("stored for the unit");
    assert_eq!(Some(rec.params()), r.accel_stage1.as_ref());
    shutdown.cancel();
    let stopped = rt.block_on(async { tokio::time::timeout(Duration::from_secs(60), daemon).await });
    stopped.expect("the daemon stops within 60 s of its shutdown").unwrap().unwrap();
}
