//! `station replay --can` over a candump log: the same simulated samples
//! sent as CAN frames (ICD section 2) and as serial frames (ICD section 1)
//! give the same calibration.

use std::io::Write;
use std::process::Command;

use station::config::{Config, InterfaceKind};
use station::path::{PathConfig, Step, Turn, TurnAxis};
use station::result::CalibrationResult;
use station::simrun::simulate;
use station_drivers::imu::can::{carries_time, encode_can_sample};
use station_drivers::imu::capture::format_candump;
use station_drivers::imu::frame::encode_sample;

fn short_path() -> PathConfig {
    let t = |axis, deg| Turn { axis, deg, rate_deg_s: 30.0, dwell_s: 12.0 };
    PathConfig {
        name: "short CAN replay test path".into(),
        align_s: 30.0,
        steps: vec![Step {
            name: "1".into(),
            inner_deg: Some(0.0),
            outer_deg: Some(0.0),
            up: None,
            inner_axis: None,
            mark_axis: None,
            settle_s: 10.0,
            turns: vec![
                t(TurnAxis::Outer, 180.0),
                t(TurnAxis::Outer, -180.0),
                t(TurnAxis::Inner, 180.0),
                t(TurnAxis::Inner, -180.0),
                t(TurnAxis::Inner, 90.0),
                t(TurnAxis::Outer, 180.0),
                t(TurnAxis::Outer, -180.0),
            ],
        }],
    }
}

fn replay(args: &[&str]) -> CalibrationResult {
    let o = Command::new(env!("CARGO_BIN_EXE_station")).arg("replay").args(args).arg("--quiet").output().unwrap();
    // 0, or 3 when the short path leaves the result out of spec: a result either way.
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(0) || (o.status.code() == Some(3) && err.contains("out of spec")),
        "replay {args:?} failed: {err}"
    );
    let out = args[args.iter().position(|a| *a == "--out").unwrap() + 1];
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

#[test]
fn candump_replay_matches_serial_replay_of_the_same_samples() {
    let dir = tempfile::tempdir().unwrap();
    // A CAN unit: 500 Hz, dither stripped inside the unit.
    let mut cfg = Config { path: short_path(), ..Config::default() };
    cfg.imu.sample_rate_hz = 500.0;
    cfg.filter.nav_rate_hz = 100.0;
    cfg.sim.dither.amplitude_arcsec = [0.0; 3];
    cfg.interface.kind = InterfaceKind::Can;
    cfg.sim.seed = 11;
    let serial = dir.path().join("run.bin");
    let candump = dir.path().join("run.log");
    let mut bin = std::io::BufWriter::new(std::fs::File::create(&serial).unwrap());
    let mut log = std::io::BufWriter::new(std::fs::File::create(&candump).unwrap());
    let mut line = String::new();
    let mut n: u64 = 0;
    simulate(&cfg, &mut |s| {
        bin.write_all(&encode_sample(s)).unwrap();
        let frames = encode_can_sample(s, cfg.interface.can.id_base, carries_time(n)).unwrap();
        let rx_us = 1_700_000_000_000_000 + (n as i64) * 2000;
        for f in frames.rx(rx_us) {
            line.clear();
            format_candump(&f, "can0", &mut line);
            log.write_all(line.as_bytes()).unwrap();
            if !line.ends_with('\n') {
                log.write_all(b"\n").unwrap();
            }
        }
        n += 1;
    })
    .unwrap();
    bin.flush().unwrap();
    log.flush().unwrap();
    drop((bin, log));
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let c = conf.to_str().unwrap();
    let from_serial =
        replay(&[serial.to_str().unwrap(), "--config", c, "--out", dir.path().join("s.json").to_str().unwrap()]);
    let from_can = replay(&[
        candump.to_str().unwrap(),
        "--can",
        "--config",
        c,
        "--out",
        dir.path().join("c.json").to_str().unwrap(),
    ]);
    let (gs, gc) = (from_serial.gyro.unwrap(), from_can.gyro.unwrap());
    // The CAN path carries the same counts; only the IMU clock between
    // base+3 frames is extrapolated, so the estimates agree far inside 1-sigma.
    // A state this short path leaves unobservable is NaN in both.
    let same = |a: f64, b: f64, tol: f64| (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol;
    let mut compared = 0;
    for k in 0..3 {
        compared += gs.scale_factor_ppm[k].is_finite() as usize + gs.bias_deg_h[k].is_finite() as usize;
        let tol = 0.01 * gs.bias_sigma_deg_h[k];
        assert!(
            same(gs.bias_deg_h[k], gc.bias_deg_h[k], tol),
            "bias {k}: {} vs {}",
            gs.bias_deg_h[k],
            gc.bias_deg_h[k]
        );
        let tol = 0.01 * gs.scale_factor_sigma_ppm[k];
        assert!(
            same(gs.scale_factor_ppm[k], gc.scale_factor_ppm[k], tol),
            "sf {k}: {} vs {} (sigma {})",
            gs.scale_factor_ppm[k],
            gc.scale_factor_ppm[k],
            gs.scale_factor_sigma_ppm[k]
        );
    }
    let (ms, mc, sig) =
        (gs.misalignment_arcsec.to_array(), gc.misalignment_arcsec.to_array(), gs.misalignment_sigma_arcsec.to_array());
    for k in 0..6 {
        compared += ms[k].is_finite() as usize;
        assert!(same(ms[k], mc[k], 0.01 * sig[k]), "misalignment {k}: {} vs {}", ms[k], mc[k]);
    }
    let (ab, ac) = (from_serial.accel.unwrap(), from_can.accel.unwrap());
    for k in 0..3 {
        compared += ab.bias_m_s2[k].is_finite() as usize;
        assert!(same(ab.bias_m_s2[k], ac.bias_m_s2[k], 0.01 * ab.bias_sigma_m_s2[k]), "accel bias {k}");
    }
    assert!(compared >= 6, "the short path observes only {compared} of 15 parameters");
    for k in 0..3 {
        let (a, b) = (gs.bias_sigma_deg_h[k], gc.bias_sigma_deg_h[k]);
        assert!(a > 0.0 && (a - b).abs() <= 0.01 * a, "bias sigma {k}: {a} vs {b}");
    }
}
