//! `filter.noise` through the built binary (issue 14): a calibration run
//! measures ARW and VRW in its own dwells and records them (`run.noise`);
//! the certificate says which noise the sigmas rest on and warns when the
//! data sheet is optimistic by more than 20 %; `filter.noise = "measured"`
//! puts the measured noise into the filter.
//!
//! The simulated unit here has twice the data sheet's ARW (0.004 against
//! `imu.arw_deg_rth = 0.002`); one capture of the default path, replayed
//! both ways. The default unit (ARW as its data sheet) gets no warning.

mod cli_support;

use std::path::Path;

use cli_support::{config, sim, station};

/// Replay `cap` with `cfg`; the result and the certificate's Markdown.
fn calibrate(dir: &Path, cap: &Path, cfg: &Path, name: &str) -> (serde_json::Value, String) {
    let out = dir.join(format!("{name}.json"));
    let o =
        station().arg("replay").arg(cap).arg("--config").arg(cfg).arg("--out").arg(&out).arg("-q").output().unwrap();
    // Wider sigmas may leave the spec (exit code 3): the result is written all the same.
    assert!(matches!(o.status.code(), Some(0) | Some(3)), "replay: {}", String::from_utf8_lossy(&o.stderr));
    let rep = dir.join(format!("{name}-report"));
    let o =
        station().arg("report").arg(&out).arg("--config").arg(cfg).arg("--out").arg(&rep).arg("-q").output().unwrap();
    // An out-of-spec certificate still is one (exit code 3).
    assert!(matches!(o.status.code(), Some(0) | Some(3)), "report: {}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    let html = std::fs::read_to_string(rep.join("report.html")).unwrap();
    assert!(html.contains("id=\"noise-source\""), "the HTML certificate has the noise section");
    (serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap(), md)
}

fn arr(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn an_optimistic_data_sheet_is_told_and_measured_noise_widens_the_sigmas() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sim_cfg = config(d, "noisy.toml", "[sim]\nseed = 3\n[sim.gyro]\narw_deg_rth = 0.004\n");
    let cap = d.join("noisy.bin");
    sim(&sim_cfg, &cap);

    let (ds, ds_md) = calibrate(d, &cap, &sim_cfg, "datasheet");
    let n = &ds["run"]["noise"];
    assert_eq!(n["source"], "datasheet");
    assert_eq!(n["datasheet_optimistic"], true, "{n}");
    // Per axis within 20 % of the simulated 0.004; VRW within 10 % of 10.
    for a in arr(&n["measured_arw_deg_rth"]) {
        assert!((a / 0.004 - 1.0).abs() < 0.2, "ARW {a} against 0.004: {n}");
    }
    for v in arr(&n["measured_vrw_ug_rthz"]) {
        assert!((v / 10.0 - 1.0).abs() < 0.1, "VRW {v} against 10: {n}");
    }
    assert!(ds_md.contains("WARNING: the data sheet is optimistic"), "{ds_md}");
    assert!(ds_md.contains("rest on the data sheet"), "{ds_md}");

    let meas_cfg = config(
        d,
        "measured.toml",
        "[filter]\nnoise = \"measured\"\n[sim]\nseed = 3\n[sim.gyro]\narw_deg_rth = 0.004\n",
    );
    let (me, me_md) = calibrate(d, &cap, &meas_cfg, "measured");
    assert_eq!(me["run"]["noise"]["source"], "measured");
    assert_eq!(me["run"]["noise"]["measured_arw_deg_rth"], n["measured_arw_deg_rth"], "same dwells, same noise");
    assert!(me_md.contains("rest on the noise measured in this run's dwells"), "{me_md}");
    assert!(!me_md.contains("WARNING"), "with the measured noise the sigmas are not too small: {me_md}");
    // The gyro sigmas rest on ARW: with twice the data sheet's, they widen.
    let (s_ds, s_me) = (arr(&ds["gyro"]["bias_sigma_deg_h"]), arr(&me["gyro"]["bias_sigma_deg_h"]));
    for (a, b) in s_ds.iter().zip(&s_me) {
        assert!(b / a > 1.3, "gyro bias sigma {a} (data sheet) -> {b} (measured)");
    }
}

#[test]
fn the_default_unit_matches_its_data_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = config(d, "default.toml", "[sim]\nseed = 4\n");
    let cap = d.join("default.bin");
    sim(&cfg, &cap);
    let (r, md) = calibrate(d, &cap, &cfg, "default");
    let n = &r["run"]["noise"];
    assert_eq!(n["datasheet_optimistic"], false, "{n}");
    let ratio = n["arw_ratio"].as_f64().unwrap();
    assert!(ratio > 0.8 && ratio < 1.2, "{n}");
    assert!(n["still_s"].as_f64().unwrap() > 600.0, "the default path's dwells: {n}");
    assert!(!md.contains("WARNING: the data sheet"), "{md}");
}
