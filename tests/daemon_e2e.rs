//! The whole station end to end on the simulated devices: the IMU on a pty,
//! the table on loopback TCP, accelerated. Short paths keep each run to a
//! few seconds of wall time.

mod station_support;

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use station::config::{Config, InterfaceKind, TableKind};
use station::control::client::Client;
use station::control::{Hub, Message, Request, RunMode, Stage, StartRequest};
use station::daemon::{JobSpec, Station};
use station::path::{BodyAxis, PathConfig, Step, Turn, TurnAxis};
use station::result::UnitIdent;
use station::store::{RunStatus, Store};
use station_drivers::imu::capture::read_serial_capture;
use station_drivers::sim::server::SimServer;
use tokio_util::sync::CancellationToken;

fn unit() -> UnitIdent {
    UnitIdent { model: "RLG-IMU".into(), serial_number: "SN-E2E".into() }
}

fn run_once(cfg: Config) -> (station::control::RunResult, Vec<Message>) {
    let rt = station_support::rt();
    rt.block_on(async move {
        let (hub, _cmds) = Hub::new();
        let mut rx = hub.subscribe();
        let station = Station::open(cfg, hub.clone()).unwrap();
        let spec = JobSpec { stage: Stage::Gyro, mode: None, unit: unit(), operator: None };
        let run = station.run_job(spec, CancellationToken::new(), CancellationToken::new());
        let rr = tokio::time::timeout(Duration::from_secs(180), run).await.expect("the run hangs");
        let mut seen = Vec::new();
        while let Ok(m) = rx.try_recv() {
            seen.push(m);
        }
        (rr, seen)
    })
}

fn capture_frames(path: &Path) -> (u64, station_drivers::imu::DecodeCounters) {
    let mut r = read_serial_capture(path.to_path_buf()).unwrap();
    let mut n = 0;
    while let Some(_s) = r.next_sample().unwrap() {
        n += 1;
    }
    (n, r.counters())
}

#[test]
fn a_table_run_over_ptys_completes_and_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = station_support::short_config(dir.path());
    let (rr, seen) = run_once(cfg.clone());
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let result_path = PathBuf::from(rr.result_path.as_deref().unwrap());
    let result: station::result::CalibrationResult =
        serde_json::from_str(&std::fs::read_to_string(&result_path).unwrap()).unwrap();
    assert_eq!(result.imu.serial_number, "SN-E2E");
    let g = result.gyro.expect("a gyro result");
    assert!(g.bias_sigma_deg_h.iter().all(|s| s.is_finite() && *s > 0.0));
    assert!(seen.iter().any(|m| matches!(m, Message::Progress(_))));
    assert!(seen.iter().any(|m| matches!(m, Message::Estimate(_))));

    let store = Store::open(&cfg.store.database).unwrap();
    let rec = store.get(rr.run).unwrap();
    assert_eq!(rec.status(), RunStatus::Completed);
    assert_eq!(rec.result.unwrap()["imu"]["serial_number"], "SN-E2E");
    let capture = rec.capture_path.unwrap();
    let (frames, counters) = capture_frames(&capture);
    assert!(frames > 100 * 2000, "{frames} frames");
    assert_eq!((counters.crc_errors, counters.lost_samples), (0, 0), "{counters:?}");
    assert!(capture.with_extension("bin.json").exists());
    // The stored result is the replay of the capture: the same numbers again.
    let replayed = station::replay::stage2_file(&cfg, &capture).unwrap();
    // As JSON: an unobservable parameter is NaN (null), which never equals itself.
    assert_eq!(serde_json::to_string(&replayed.gyro).unwrap(), serde_json::to_string(&Some(g)).unwrap());
}

/// Forwards table lines to `upstream` and records what the station sent.
fn logging_proxy(upstream: std::net::SocketAddr) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let log = Arc::new(Mutex::new(Vec::new()));
    let l2 = log.clone();
    std::thread::spawn(move || {
        for conn in listener.incoming() {
            let Ok(conn) = conn else { return };
            let log = l2.clone();
            std::thread::spawn(move || {
                let mut up = TcpStream::connect(upstream).unwrap();
                let mut up_r = BufReader::new(up.try_clone().unwrap());
                let mut down_w = conn.try_clone().unwrap();
                let mut lines = BufReader::new(conn);
                let mut line = String::new();
                while lines.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
                    log.lock().unwrap().push(line.trim().to_string());
                    if up.write_all(line.as_bytes()).is_err() {
                        return;
                    }
                    let mut reply = String::new();
                    if up_r.read_line(&mut reply).unwrap_or(0) == 0 || down_w.write_all(reply.as_bytes()).is_err() {
                        return;
                    }
                    line.clear();
                }
            });
        }
    });
    (addr, log)
}

/// The simulated station started by the test, the station pointed at it as
/// at real devices: the IMU as a serial device, the table over TCP.
fn external_sim(cfg: &mut Config) -> (SimServer, Arc<Mutex<Vec<String>>>) {
    let server = SimServer::start(station_support::external_serve_config(cfg)).unwrap();
    let (addr, log) = logging_proxy(server.table_addr().unwrap());
    cfg.interface.kind = InterfaceKind::Serial;
    cfg.interface.serial.device = server.imu_path();
    cfg.table.kind = TableKind::Tcp;
    cfg.table.address = addr;
    (server, log)
}

#[test]
fn a_table_fault_mid_move_stops_the_table_and_fails_the_run_keeping_the_capture() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::short_config(dir.path());
    // Moves: inner to 0, outer to 0, then the first half turn faults halfway.
    cfg.sim.faults.table_fault_on_move = Some(3);
    let (server, log) = external_sim(&mut cfg);
    let (rr, _) = run_once(cfg.clone());
    drop(server);
    assert_eq!(rr.status, "failed");
    let reason = rr.reason.unwrap();
    assert!(reason.contains("fault"), "{reason}");
    let log = log.lock().unwrap();
    // The third motion command is the move that faults.
    let third = log.iter().enumerate().filter(|(_, l)| l.starts_with(":DEM:")).nth(2).expect("three moves commanded").0;
    assert!(!log[..third].iter().any(|l| l.starts_with(":MODE:OFF")), "{log:?}");
    assert!(log[third..].iter().any(|l| l == ":MODE:OFF ALL"), "no :MODE:OFF ALL after the fault: {log:?}");
    let store = Store::open(&cfg.store.database).unwrap();
    let rec = store.get(rr.run).unwrap();
    assert!(matches!(rec.status(), RunStatus::Failed(r) if r.contains("fault")));
    let (frames, _) = capture_frames(&rec.capture_path.unwrap());
    assert!(frames > 60 * 2000, "the capture is kept: {frames} frames");
}

#[test]
fn the_imu_port_vanishing_mid_run_is_reported_and_the_run_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::short_config(dir.path());
    // Gone for a wall second (100 s of IMU time at this speed) during the alignment dwell.
    cfg.sim.faults.vanish_at_s = Some(30.0);
    cfg.sim.faults.vanish_for_s = 1.0;
    let (rr, seen) = run_once(cfg.clone());
    // A run that carries on is told as a warning, never as an error.
    let warnings: Vec<&str> =
        seen.iter().filter_map(|m| if let Message::Warning(e) = m { Some(e.message.as_str()) } else { None }).collect();
    assert!(warnings.iter().any(|e| e.contains("IMU lost")), "{warnings:?}");
    assert!(warnings.iter().any(|e| e.contains("IMU back")), "{warnings:?}");
    assert!(!seen.iter().any(|m| matches!(m, Message::Error(_))), "{seen:?}");
    assert_eq!(rr.status, "completed", "{:?} {warnings:?}", rr.reason);
    let result = rr.result.unwrap();
    assert!(result.run["executor"]["outages"].as_u64().unwrap() >= 1, "{:?}", result.run["executor"]);
    assert!(result.run["executor"]["dwell_restarts"].as_u64().unwrap() >= 1);
}

#[test]
fn an_operator_run_driven_over_the_control_socket_completes() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::short_config(dir.path());
    cfg.table.kind = TableKind::None;
    cfg.control.auto_confirm = Some(false);
    cfg.path = PathConfig {
        name: "short operator path".into(),
        align_s: 60.0,
        steps: vec![Step {
            name: "1: X up, a half turn about the vertical".into(),
            inner_deg: None,
            outer_deg: None,
            up: Some(BodyAxis::PlusX),
            inner_axis: None,
            mark_axis: None,
            settle_s: 10.0,
            turns: vec![Turn { axis: TurnAxis::Vertical, deg: 180.0, rate_deg_s: 30.0, dwell_s: 10.0 }],
        }],
    };
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    let socket = cfg.control.socket.clone();
    let rt = station_support::rt();
    let station_support::Daemon { shutdown, task: daemon, mut ctl } = station_support::start_daemon(&rt, &cfg);
    let mut watch = Client::connect(&socket).unwrap();
    watch.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    assert!(matches!(watch.call(&Request::Watch).unwrap(), Message::Status(_)));
    // A script waiting on the run: `station ctl watch --until-done` exits with its outcome.
    let waiter = std::process::Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["ctl", "--json", "--socket"])
        .arg(&socket)
        .args(["watch", "--until-done"])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // A serial number that would name files badly, or reach a terminal as
    // escapes, is refused before a run exists.
    for bad in ["../etc", "SN\u{1b}[2J", &"9".repeat(65)] {
        let unit = station::control::UnitRequest { model: None, serial_number: Some(bad.to_string()) };
        let req = Request::Start(StartRequest {
            unit: Some(unit),
            stage: Stage::Gyro,
            mode: Some(RunMode::Operator),
            operator: None,
        });
        match ctl.call(&req).unwrap() {
            Message::Error(e) => assert!(e.message.contains("serial number"), "{}", e.message),
            m => panic!("{bad:?} -> {m:?}"),
        }
    }
    // So is an operator name that would reach a certificate as escapes.
    let bad_operator = Request::Start(StartRequest {
        unit: None,
        stage: Stage::Gyro,
        mode: Some(RunMode::Operator),
        operator: Some("A\u{1b}[2J".into()),
    });
    match ctl.call(&bad_operator).unwrap() {
        Message::Error(e) => assert!(e.message.contains("operator name"), "{}", e.message),
        m => panic!("{m:?}"),
    }
    let start = Request::Start(StartRequest {
        unit: None,
        stage: Stage::Gyro,
        mode: Some(RunMode::Operator),
        operator: Some("A. Smith".into()),
    });
    match ctl.call(&start).unwrap() {
        Message::Status(s) => assert!(s.run.is_some() || s.state != station::control::State::Idle),
        m => panic!("{m:?}"),
    }
    // A second start while running is refused; garbage does not hurt the run.
    assert!(matches!(ctl.call(&start).unwrap(), Message::Error(_)));
    ctl.send_raw("{\"class\":\"confirm\",\"oops\":\n").unwrap();
    assert!(matches!(ctl.recv().unwrap(), Message::Error(_)));
    let mut prompts = Vec::new();
    let result = loop {
        match watch.recv().unwrap() {
            Message::Prompt(p) => {
                prompts.push(p.text.clone());
                // The scripted operator: confirm at once; the station waits
                // for the (simulated) motion and the engine's "still".
                match ctl.call(&Request::Confirm).unwrap() {
                    Message::Status(_) => {}
                    m => panic!("confirm: {m:?}"),
                }
            }
            Message::Result(r) => break r,
            _ => {}
        }
    };
    assert_eq!(result.status, "completed", "{:?}", result.reason);
    let mut waiter = waiter;
    let code = station_support::wait_child(&mut waiter, Duration::from_secs(60), "ctl watch --until-done").code();
    assert_eq!(code, Some(station::cli::exit::of_run(&result) as i32), "{:?}", result.spec_failures);
    assert_eq!(prompts.len(), 2, "{prompts:?}");
    // The operator and the station are stored with the run, in its result.
    let file = std::fs::read_to_string(result.result_path.as_ref().expect("a result file")).unwrap();
    let stored: serde_json::Value = serde_json::from_str(&file).unwrap();
    assert_eq!(stored["run"]["operator"], "A. Smith");
    assert_eq!(stored["run"]["station"], cfg.station.resolved_name().as_str());
    assert!(prompts[0].contains("+X face up"));
    assert!(prompts[1].contains("180 deg counter-clockwise"));
    shutdown.cancel();
    let stopped = rt.block_on(async { tokio::time::timeout(Duration::from_secs(60), daemon).await });
    stopped.expect("the daemon stops within 60 s of its shutdown").unwrap().unwrap();
    assert!(!socket.exists(), "the socket is removed at shutdown");
    // And in the store's row: `results list` and the certificate show it.
    let store = station::store::Store::open_existing(&cfg.store.database).unwrap();
    let row = store.get(result.run).unwrap();
    assert_eq!(row.summary.operator.as_deref(), Some("A. Smith"));
    assert_eq!(row.summary.station, cfg.station.resolved_name());
}

#[test]
fn sigterm_mid_run_leaves_an_interrupted_run_whose_capture_replays() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::short_config(dir.path());
    cfg.sim.speedup = 20.0;
    let cfg_path = dir.path().join("station.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_station"))
        // The short test path cannot observe every parameter; this test is
        // about the signal, not the path check.
        .args(["run", "--allow-unobservable", "--config"])
        .arg(&cfg_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Past the alignment: the table is turning in step 1.
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(out.read_line(&mut line).unwrap() > 0, "the run ended before step 1");
        if line.starts_with("step 1/1") && line.contains("table: turn") {
            break;
        }
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    // Read the rest beside a bounded wait: a child that does not stop is killed, and its stdout ends.
    let reader = std::thread::spawn(move || {
        let mut rest = String::new();
        let _ = std::io::Read::read_to_string(&mut out, &mut rest);
        rest
    });
    let status = station_support::wait_child(&mut child, Duration::from_secs(60), "station run after SIGTERM");
    let rest = reader.join().unwrap();
    assert_eq!(status.code(), Some(130), "{rest}");
    assert!(rest.contains("interrupted"), "{rest}");

    let store = Store::open(&cfg.store.database).unwrap();
    let runs = store.list().unwrap();
    let rec = store.get(runs[0].id).unwrap();
    assert_eq!(rec.status(), RunStatus::Interrupted);
    let capture = rec.capture_path.unwrap();
    let (frames, counters) = capture_frames(&capture);
    assert!(frames > 60 * 2000, "{frames}");
    assert_eq!(counters.crc_errors, 0);
    let replayed = station::replay::stage2_file(&cfg, &capture).unwrap();
    assert!(replayed.gyro.is_some());
}

/// A CAN station whose interface is not there (this kernel has no SocketCAN
/// at all) fails the run at once with what to check, and keeps the capture,
/// a candump log with its sidecar.
#[test]
fn a_can_run_without_the_interface_fails_at_once_saying_what_to_check() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::short_config(dir.path());
    cfg.interface.kind = InterfaceKind::Can;
    cfg.interface.can.interface = "can7".into();
    cfg.imu.sample_rate_hz = 500.0;
    cfg.filter.nav_rate_hz = 100.0;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    let (rr, _) = run_once(cfg.clone());
    assert_eq!(rr.status, "failed");
    let reason = rr.reason.unwrap();
    assert!(reason.contains("CAN interface can7") && reason.contains("ip link show can7"), "{reason}");
    let capture = PathBuf::from(rr.capture_path.expect("a capture path"));
    assert_eq!(capture.extension().and_then(|e| e.to_str()), Some("log"));
    let meta = station_drivers::imu::capture::CaptureMeta::load_for(&capture).unwrap().expect("the sidecar");
    assert_eq!(meta.format, station_drivers::imu::capture::CaptureFormat::Candump);
}
