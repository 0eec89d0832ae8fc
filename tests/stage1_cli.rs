//! Stage 1 as a user runs it, through the `station` binary on the simulated
//! station: `station run --stage accel` measures live on the simulated table
//! and stores the unit's parameters, `station replay --stage accel`
//! reproduces them from the recording, stage 2 (`station replay`) applies
//! the newest and says which; a bad position (table fault, unit moved in a
//! dwell) is re-measured or refused by name; an operator fixture is refused.

use std::path::{Path, PathBuf};
use std::process::Command;

use station::config::Config;
use station::path::BodyAxis;
use station::result::CalibrationResult;
use station::stage1::{self, store, Stage1Position, Stage1PositionSpec};
use station_drivers::imu::capture::{CaptureMeta, SerialCaptureReader};
use station_drivers::imu::frame::encode_sample;

fn station(dir: &Path, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_station"))
        .current_dir(dir)
        .env("RUST_LOG", "warn")
        .args(args)
        .output()
        .expect("run station");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn write_config(dir: &Path, cfg: &Config) {
    std::fs::write(dir.join("station.toml"), cfg.to_toml()).unwrap();
}

fn read_result(p: &Path) -> CalibrationResult {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The value after `key` on the line that has it.
fn after<'a>(text: &'a str, key: &str) -> &'a str {
    let i = text.find(key).unwrap_or_else(|| panic!("no {key:?} in:\n{text}")) + key.len();
    text[i..].split_whitespace().next().unwrap()
}

fn stage1_run(dir: &Path) -> (String, PathBuf) {
    let (ok, out, err) = station(dir, &["run", "--stage", "accel"]);
    assert!(ok, "station run --stage accel failed:\n{out}\n{err}");
    let capture = dir.join(after(&out, "raw capture: "));
    (out, capture)
}

#[test]
fn run_stores_replay_reproduces_and_stage2_applies_the_newest() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut cfg = Config::default();
    cfg.sim.accel = station_drivers::sim::SimAccelConfig::stage1_example();
    // The live run at 400x real time: seconds, not half a minute.
    cfg.sim.speedup = 400.0;
    write_config(dir, &cfg);

    // Stage 1 end to end on the simulated table.
    let (out, capture) = stage1_run(dir);
    assert!(out.contains("24 positions used"), "{out}");
    let rec1 = store::newest(&dir.join(&cfg.store.results_dir), "SN0001").unwrap().expect("a stored record");
    assert!(out.contains(&rec1.id), "{out}");
    let est = rec1.params().clone();
    // The simulated unit's stage-1 errors (on in a stage-1 run) come back within 3 sigma.
    let truth = &cfg.sim.accel;
    for k in 0..3 {
        let e = est.bias_m_s2[k] - truth.bias_m_s2[k];
        assert!(e.abs() < 3.0 * est.bias_sigma_m_s2[k] && e.abs() < 2e-5, "bias {k}: err {e:e}");
        let e = est.scale_factor_ppm[k] - truth.scale_factor_ppm[k];
        assert!(e.abs() < 3.0 * est.scale_factor_sigma_ppm[k] && e.abs() < 5.0, "sf {k}: err {e}");
    }
    let (m, ms, mt) = (
        est.misalignment_arcsec.to_array(),
        est.misalignment_sigma_arcsec.to_array(),
        truth.misalignment_arcsec.full_array(),
    );
    for k in 0..6 {
        let e = m[k] - mt[k];
        assert!(e.abs() < 3.0 * ms[k] && e.abs() < 3.0, "mis {k}: err {e}");
    }

    // The recording replays to the same parameters, bit for bit.
    let cap = capture.to_str().unwrap();
    let (ok, rout, err) =
        station(dir, &["replay", "--stage", "accel", cap, "--config", "station.toml", "--out", "s1.json"]);
    assert!(ok, "{rout}\n{err}");
    assert!(rout.contains("P24"), "per-position residuals are printed:\n{rout}");
    let replayed = read_result(&dir.join("s1.json"));
    assert_eq!(replayed.accel_stage1.as_ref(), Some(&est));
    assert_eq!(replayed.imu.serial_number, "SN0001");

    // A second stage 1 is newer and wins.
    std::thread::sleep(std::time::Duration::from_millis(5));
    stage1_run(dir);
    let all = store::list(&dir.join(&cfg.store.results_dir), "SN0001").unwrap();
    assert_eq!(all.len(), 2);
    let rec2 = all.last().unwrap();
    assert_ne!(rec2.id, rec1.id);
    assert!(rec2.date > rec1.date);

    // Stage 2 on the same simulated unit applies the newest and says which.
    let (ok, o, e) = station(dir, &["sim", "--out", "s2.bin", "--truth", "truth2.json"]);
    assert!(ok, "{o}\n{e}");
    let truth2 = read_result(&dir.join("truth2.json"));
    assert_eq!(
        truth2.accel_stage1.as_ref().unwrap().bias_m_s2,
        cfg.sim.accel.bias_m_s2,
        "the unit has its stage-1 errors"
    );
    let (ok, o, e) = station(dir, &["replay", "s2.bin", "--config", "station.toml", "--out", "s2.json"]);
    assert!(ok, "{o}\n{e}");
    assert!(o.contains(&format!("stage-1 compensation applied: stage-1 record {}", rec2.id)), "{o}");
    let r2 = read_result(&dir.join("s2.json"));
    let applied = &r2.run["stage1_applied"];
    assert_eq!(applied["id"], rec2.id.as_str());
    assert_eq!(applied["date"], rec2.date.as_str());
    assert_eq!(dir.join(applied["path"].as_str().unwrap()), rec2.path);
    // With the compensation the stage-2 accelerometer bias is the turn-on bias.
    let (a, ta) = (r2.accel.as_ref().unwrap(), truth2.accel.as_ref().unwrap());
    for k in 0..3 {
        let e = a.bias_m_s2[k] - ta.bias_m_s2[k];
        assert!(
            e.abs() < 3.0 * a.bias_sigma_m_s2[k],
            "stage-2 accel bias {k}: err {e:e} sigma {:e}",
            a.bias_sigma_m_s2[k]
        );
    }

    // The user chooses: the older record by file, or none at all.
    let rec1_path = rec1.path.to_str().unwrap();
    let (ok, o, e) =
        station(dir, &["replay", "s2.bin", "--config", "station.toml", "--out", "s2a.json", "--stage1", rec1_path]);
    assert!(ok, "{o}\n{e}");
    assert!(o.contains(&format!("stage-1 compensation applied: stage-1 record {}", rec1.id)), "{o}");
    assert_eq!(read_result(&dir.join("s2a.json")).run["stage1_applied"]["id"], rec1.id.as_str());
    let (ok, o, e) =
        station(dir, &["replay", "s2.bin", "--config", "station.toml", "--out", "s2n.json", "--stage1", "none"]);
    assert!(ok, "{o}\n{e}");
    assert!(o.contains("stage-1 compensation: none (--stage1 none)"), "{o}");
    assert_eq!(read_result(&dir.join("s2n.json")).run["stage1_applied"], false);

    // Another unit has no record: stage 2 says so and applies none.
    let mut c = cfg.clone();
    c.imu.serial_number = "SN0002".into();
    std::fs::write(dir.join("other.toml"), c.to_toml()).unwrap();
    let (ok, o, e) = station(dir, &["sim", "--config", "other.toml", "--out", "o.bin"]);
    assert!(ok, "{o}\n{e}");
    let (ok, o, e) = station(dir, &["replay", "o.bin", "--config", "other.toml", "--out", "o.json"]);
    assert!(ok, "{o}\n{e}");
    assert!(o.contains("stage-1 compensation: none stored for this unit"), "{o}");
    assert_eq!(read_result(&dir.join("o.json")).run["stage1_applied"], false);
    // And another unit's record is refused by name.
    let (ok, o, e) =
        station(dir, &["replay", "o.bin", "--config", "other.toml", "--out", "x.json", "--stage1", rec1_path]);
    assert!(!ok, "{o}");
    assert!(e.contains("it is unit SN0001's, and the capture is unit SN0002's"), "{e}");
}

#[test]
fn a_table_fault_is_re_measured_and_an_operator_fixture_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut cfg = Config::default();
    cfg.sim.speedup = 400.0;
    cfg.stage1.dwell_s = 30.0;
    // The 7th move: position P04's inner-axis move (each position moves both axes).
    cfg.sim.faults.table_fault_on_move = Some(7);
    write_config(dir, &cfg);
    let (ok, out, err) = station(dir, &["run", "--stage", "accel"]);
    assert!(ok, "{out}\n{err}");
    let line = out.lines().find(|l| l.starts_with("!!! position P04")).unwrap_or_else(|| panic!("{out}"));
    assert!(line.contains("latched a fault") && line.contains("measuring it again (1 of 2)"), "{line}");
    assert!(out.contains("24 positions used"), "{out}");
    assert!(store::newest(&dir.join(&cfg.store.results_dir), "SN0001").unwrap().is_some());

    // No table: stage 1 is refused before anything starts, and says why.
    cfg.table.kind = station::config::TableKind::None;
    cfg.path = station::path::default_operator_path();
    write_config(dir, &cfg);
    let (ok, out, _) = station(dir, &["run", "--stage", "accel"]);
    assert!(!ok, "{out}");
    assert!(out.contains("stage 1 needs the precise rate table") && out.contains("table.kind"), "{out}");
    let (ok, out, _) = station(dir, &["results", "list"]);
    assert!(ok && out.contains("failed"), "{out}");
}

/// The unit tilts by `tilt_rad` about body x halfway through `pos`'s dwell
/// (it moved in its fixture): the counts after that see gravity turned.
fn tilt_in_dwell(capture: &Path, pos: &Stage1Position, tilt_rad: f64, cfg: &Config) {
    let mut r = SerialCaptureReader::open(capture).unwrap();
    let mut bytes = Vec::new();
    // The recording's time base: the IMU clock, unwrapped from the first sample.
    let (mut t_us, mut last) = (0u64, None::<u32>);
    let t_mid = 0.5 * (pos.t_start_s + pos.t_end_s);
    let g = stage1::site_gravity_m_s2(&cfg.site);
    let up = pos.up_body();
    // Gravity's reaction (up) turned about x by the tilt, minus the untilted one.
    let (s, c) = tilt_rad.sin_cos();
    let turned = nalgebra::Vector3::new(up.x, c * up.y - s * up.z, s * up.y + c * up.z);
    let df = (turned - up) * g;
    let mut carry = [0.0f64; 3];
    while let Some(mut smp) = r.next_sample().unwrap() {
        match last {
            Some(l) => t_us += smp.t_us.wrapping_sub(l) as u64,
            None => t_us = smp.t_us as u64,
        }
        last = Some(smp.t_us);
        let t = t_us as f64 * 1e-6;
        if t > t_mid && t < pos.t_end_s {
            for k in 0..3 {
                carry[k] += df[k] / cfg.imu.sample_rate_hz / cfg.imu.accel_pulse_m_s[k];
                let n = carry[k].round();
                carry[k] -= n;
                smp.accel_counts[k] += n as i32;
            }
        }
        bytes.extend_from_slice(&encode_sample(&smp));
    }
    std::fs::write(capture, bytes).unwrap();
}

#[test]
fn a_unit_that_moved_in_a_dwell_is_refused_unless_re_measured() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut cfg = Config::default();
    cfg.sim.speedup = 400.0;
    cfg.stage1.dwell_s = 30.0;
    // A re-measurement of P07 at the end, on the table's own mount again.
    let p7 = cfg.stage1.positions[6].clone();
    cfg.stage1.positions.push(Stage1PositionSpec { up: Some(BodyAxis::PlusZ), ..p7 });
    write_config(dir, &cfg);
    let (out, capture) = stage1_run(dir);
    let meta = CaptureMeta::load_for(&capture).unwrap().unwrap();
    let positions = stage1::positions_from_sidecar(&meta.extra).unwrap();
    assert_eq!(positions.len(), 25, "{out}");
    assert!((positions[6].c_b_n() - positions[24].c_b_n()).norm() < 1e-9, "P25 is P07's pose");
    // P07's dwell: the unit tilts by 30 arcsec halfway through.
    tilt_in_dwell(&capture, &positions[6], 30.0f64.to_radians() / 3600.0, &cfg);
    let cap = capture.to_str().unwrap();

    // Measured again (P25): P07 is not used, P25 stands in.
    let (ok, out, err) =
        station(dir, &["replay", "--stage", "accel", cap, "--config", "station.toml", "--out", "a.json"]);
    assert!(ok, "{out}\n{err}");
    let p07 = out.lines().find(|l| l.starts_with("P07")).unwrap();
    assert!(p07.contains("not used") && p07.contains("re-measured"), "{out}");
    assert!(out.contains("24 positions used"), "{out}");

    // Without the re-measurement the run is refused, the position named.
    let mut meta = meta;
    let mut short = positions.clone();
    short.truncate(24);
    meta.extra.insert(stage1::SIDECAR_KEY.into(), stage1::positions_to_sidecar(&short));
    let sidecar = station_drivers::imu::capture::sidecar_path(&capture);
    std::fs::write(&sidecar, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    let (ok, out, err) =
        station(dir, &["replay", "--stage", "accel", cap, "--config", "station.toml", "--out", "b.json"]);
    assert!(!ok, "{out}");
    assert!(err.contains("stage 1 refused") && err.contains("P07") && err.contains("re-measure"), "{err}");
    assert!(!dir.join("b.json").exists());
}
