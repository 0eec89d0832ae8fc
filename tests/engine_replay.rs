//! `station replay` over a serial capture of a simulated run: the result
//! file is written, parses, carries the observability, and two replays of
//! the same capture give byte-identical files.

use std::io::Write;
use std::process::Command;

use station::config::Config;
use station::path::{PathConfig, Step, Turn, TurnAxis};
use station::result::CalibrationResult;
use station::simrun::simulate;
use station_drivers::imu::frame::encode_sample;

fn short_path() -> PathConfig {
    let t = |axis, deg| Turn { axis, deg, rate_deg_s: 30.0, dwell_s: 12.0 };
    PathConfig {
        name: "short replay test path".into(),
        align_s: 30.0,
        steps: vec![
            Step {
                name: "1".into(),
                inner_deg: Some(0.0),
                outer_deg: Some(0.0),
                up: None,
                inner_axis: None,
                mark_axis: None,
                settle_s: 10.0,
                turns: vec![t(TurnAxis::Outer, 180.0), t(TurnAxis::Outer, -180.0)],
            },
            Step {
                name: "2".into(),
                inner_deg: Some(90.0),
                outer_deg: Some(0.0),
                up: None,
                inner_axis: None,
                mark_axis: None,
                settle_s: 10.0,
                turns: vec![t(TurnAxis::Inner, 180.0), t(TurnAxis::Inner, -180.0)],
            },
        ],
    }
}

#[test]
fn replay_twice_gives_identical_result_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config { path: short_path(), ..Config::default() };
    cfg.sim.seed = 7;
    let cap = dir.path().join("run.bin");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&cap).unwrap());
    simulate(&cfg, &mut |s| f.write_all(&encode_sample(s)).unwrap()).unwrap();
    f.flush().unwrap();
    drop(f);
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let mut outs = Vec::new();
    for k in 0..2 {
        let out = dir.path().join(format!("result{k}.json"));
        let o = Command::new(env!("CARGO_BIN_EXE_station"))
            .args(["replay", cap.to_str().unwrap(), "--config", conf.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stdout.contains("bias x (deg/h)") && stdout.contains("observability"), "{stdout}\n{stderr}");
        let bytes = std::fs::read(&out).unwrap();
        // The exit code tells the spec's verdict (README, "Exit codes"): this
        // short path leaves parameters unobservable, so it is out of spec.
        let result: CalibrationResult = serde_json::from_slice(&bytes).unwrap();
        let failures = station::report::spec_failures(&result, &cfg.spec);
        assert!(!failures.is_empty());
        assert_eq!(o.status.code(), Some(3), "{stdout}\n{stderr}");
        assert!(stderr.contains("out of spec") && stderr.contains(&failures[0]), "{stderr}");
        outs.push(bytes);
    }
    assert_eq!(outs[0], outs[1], "two replays of one capture differ");
    let r: serde_json::Value = serde_json::from_slice(&outs[0]).unwrap();
    assert_eq!(r["schema"], "station.result/1");
    assert_eq!(r["run"]["passes"], 2);
    assert!(r["run"]["observability"]["eps_x"]["sigma"].as_f64().unwrap() > 0.0);
    assert!(r["run"]["steps"].as_array().unwrap().len() >= 2);
    // A result with every state observable parses back into the schema type.
    if r["run"]["unobservable"].as_array().unwrap().is_empty() {
        let _: CalibrationResult = serde_json::from_slice(&outs[0]).unwrap();
    }
}

#[test]
fn replay_refuses_a_capture_without_samples() {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("empty.bin");
    std::fs::write(&cap, b"no frames here").unwrap();
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, Config::default().to_toml()).unwrap();
    let out = dir.path().join("r.json");
    let o = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["replay", cap.to_str().unwrap(), "--config", conf.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no samples"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.exists());
}

/// The replay runs the front-end on the thread that decodes the capture and
/// the filter on its own (`engine::calibrate_increments`); the daemon and
/// `engine::calibrate` run both in line (`Engine::push`). Same increments,
/// same result to the bit, on a lossy link and with a stage-1 record (the
/// front-end's accelerometer compensation and the consider analysis).
#[test]
fn the_front_end_on_the_decoding_thread_gives_the_in_line_engines_result_to_the_bit() {
    use station::result::{AccelStage1Result, Misalignment};
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config { path: short_path(), ..Config::default() };
    cfg.sim.seed = 11;
    cfg.sim.faults.drop_probability = 1e-3;
    cfg.sim.faults.drop_bursts_per_min = 2.0;
    let cap = dir.path().join("lossy.bin");
    let mut samples = Vec::new();
    let mut f = std::io::BufWriter::new(std::fs::File::create(&cap).unwrap());
    simulate(&cfg, &mut |s| {
        f.write_all(&encode_sample(s)).unwrap();
        samples.push(*s);
    })
    .unwrap();
    f.flush().unwrap();
    drop(f);
    let record = AccelStage1Result {
        bias_m_s2: [2e-5, -1e-5, 3e-5],
        scale_factor_ppm: [40.0, -25.0, 10.0],
        scale_factor_sigma_ppm: [0.5; 3],
        misalignment_sigma_arcsec: Misalignment::from_array([0.8; 6]),
        ..AccelStage1Result::default()
    };
    let capture = station::replay::Capture::open(&cap, false).unwrap();
    for stage1 in [None, Some(&record)] {
        let replayed = station::replay::stage2(&cfg, &capture, stage1, 2, &mut |_, _| {}, &|| {}).unwrap();
        let in_line = station::engine::calibrate(
            &cfg.engine(),
            stage1,
            2,
            |_| Ok::<_, String>(samples.iter().copied()),
            &mut |_, _| {},
        )
        .unwrap();
        let link = &in_line.run["link"];
        assert!(link["lost_samples"].as_u64().unwrap() > 50 && link["bridged_samples"].as_u64().unwrap() > 0, "{link}");
        for key in ["link", "samples", "observability", "steps"] {
            assert!(!in_line.run[key].is_null(), "run.{key}");
            assert_eq!(replayed.run[key], in_line.run[key], "run.{key}, stage 1 {}", stage1.is_some());
        }
        let json = |r: &CalibrationResult| serde_json::to_string(&(&r.gyro, &r.accel)).unwrap();
        assert_eq!(json(&replayed), json(&in_line), "stage 1 {}", stage1.is_some());
    }
}
