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
                settle_s: 10.0,
                turns: vec![t(TurnAxis::Outer, 180.0), t(TurnAxis::Outer, -180.0)],
            },
            Step {
                name: "2".into(),
                inner_deg: Some(90.0),
                outer_deg: Some(0.0),
                up: None,
                inner_axis: None,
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
