//! `station verify` through the built binary (issue 14): the simulated unit
//! with the default errors is calibrated on the default path (`station sim`,
//! `station replay`, `station results export --format comp`: its own
//! compensation), then two static captures of it (other seeds: other noise,
//! the same unit) are verified with and without that compensation.
//!
//! Asserted, per static capture:
//! - with the compensation the drift rate is at least 5 times smaller than
//!   with `--no-comp` (the raw 0.05 deg/h biases and the misalignments);
//! - the measured drift lies in the prediction's central 95 % (a Monte Carlo
//!   of the same alignment and navigator with residual biases drawn from
//!   the file's sigmas and the data sheet's ARW and VRW, docs/verify.md);
//! - the JSON keys, the plot, and bit-identical output on a repeat.
//!
//! And the clear errors: no compensation file, one of the wrong format, and
//! a capture that never holds still long enough to align.

mod cli_support;

use std::path::{Path, PathBuf};

use cli_support::{config, ok, sim, station};

/// A still capture: `minutes` on the table, seed `seed`.
fn static_config(dir: &Path, seed: u64, minutes: f64) -> PathBuf {
    let body = format!(
        "[path]\nname = \"static\"\nalign_s = 60\n[[path.steps]]\nname = \"still\"\nsettle_s = {}\n[sim]\nseed = {seed}\n",
        minutes * 60.0 - 60.0
    );
    config(dir, &format!("static{seed}.toml"), &body)
}

fn verify(cap: &Path, cfg: &Path, comp: Option<&Path>, out: Option<&Path>) -> serde_json::Value {
    let mut c = station();
    c.arg("verify").arg(cap).arg("--config").arg(cfg).arg("--json");
    match comp {
        Some(p) => c.arg("--comp").arg(p),
        None => c.arg("--no-comp"),
    };
    if let Some(o) = out {
        c.arg("--out").arg(o);
    }
    serde_json::from_str(&ok(c.output().unwrap(), "verify")).unwrap()
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing or not a number"))
}

#[test]
fn its_own_calibration_cuts_the_drift_as_its_sigmas_predict() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The calibration: the default path, the default unit (seed 1).
    let cal_cfg = config(d, "cal.toml", "");
    let cal = d.join("cal.bin");
    sim(&cal_cfg, &cal);
    let result = d.join("cal.result.json");
    ok(
        station()
            .arg("replay")
            .arg(&cal)
            .arg("--config")
            .arg(&cal_cfg)
            .arg("--out")
            .arg(&result)
            .arg("-q")
            .output()
            .unwrap(),
        "replay",
    );
    let comp = d.join("unit.comp");
    ok(
        station()
            .args(["results", "export"])
            .arg(&result)
            .args(["--format", "comp", "--out"])
            .arg(&comp)
            .output()
            .unwrap(),
        "export",
    );
    for seed in [2, 3] {
        // 10 min of alignment (verify.align_s), 30 of navigation.
        let cfg = static_config(d, seed, 40.0);
        let cap = d.join(format!("static{seed}.bin"));
        sim(&cfg, &cap);
        let out = d.join(format!("out{seed}"));
        let with = verify(&cap, &cfg, Some(&comp), Some(&out));
        let without = verify(&cap, &cfg, None, None);
        let (dw, dn) = (f(&with, "drift_nmi_h"), f(&without, "drift_nmi_h"));
        let p = &with["prediction"];
        let (lo, hi) = (p["drift_nmi_h_interval"][0].as_f64().unwrap(), p["drift_nmi_h_interval"][1].as_f64().unwrap());
        eprintln!(
            "seed {seed}: drift {dw:.4} nmi/h with comp, {dn:.4} without ({:.1}x); predicted {:.4} [{lo:.4}, {hi:.4}]; CEP {:.1} m / {:.1} m",
            dn / dw,
            f(&with, "predicted_drift_nmi_h"),
            f(&with, "cep_m"),
            f(&without, "cep_m")
        );
        assert!(dw > 0.0 && 5.0 * dw <= dn, "seed {seed}: {dw} nmi/h with the compensation, {dn} without");
        assert!(lo <= dw && dw <= hi, "seed {seed}: measured {dw} nmi/h outside the predicted [{lo}, {hi}]");
        assert_eq!(with["within_prediction"], true);
        assert!(without["prediction"].is_null() && without["compensated"] == false);
        for v in [&with, &without] {
            assert!((f(v, "duration_s") - 1800.0).abs() < 2.0, "navigated {} s", f(v, "duration_s"));
            assert!(f(v, "cep_m") > 0.0 && f(v, "cep_m") <= f(v, "max_radial_error_m"));
            assert_eq!(v["series"].as_array().unwrap().len(), 180);
        }
        assert!(f(&with, "velocity_error_rms_m_s") < f(&without, "velocity_error_rms_m_s"));
        let svg = std::fs::read_to_string(out.join("position_error.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("drift rate") && svg.contains("predicted"), "plot");
        let again = verify(&cap, &cfg, Some(&comp), None);
        assert_eq!(again, with, "same capture, config and file: identical verification");
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 4 minutes still: short of the 10 minutes the alignment needs.
    let cfg = static_config(d, 5, 4.0);
    let cap = d.join("short.bin");
    sim(&cfg, &cap);
    let run = |comp: &str| {
        let o = station().arg("verify").arg(&cap).arg("--config").arg(&cfg).args(["--comp", comp]).output().unwrap();
        assert!(!o.status.success(), "{comp}: should fail");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let missing = d.join("none.comp");
    let e = run(missing.to_str().unwrap());
    assert!(e.contains("cannot read the compensation file") && e.contains("--format comp"), "{e}");
    let wrong = d.join("wrong.comp");
    std::fs::write(&wrong, "format station.comp/2\ngyro.bias_rad_s 0 0 0\n").unwrap();
    let e = run(wrong.to_str().unwrap());
    assert!(e.contains("station.comp/1") && e.contains("station.comp/2"), "{e}");
    let json = d.join("result.json");
    std::fs::write(&json, "{\"schema\": \"station.result/1\"}\n").unwrap();
    let e = run(json.to_str().unwrap());
    assert!(e.contains("not a usable station.comp/1 file"), "{e}");
    // A valid file, and the capture never holds still for the alignment.
    let good = d.join("identity.comp");
    std::fs::write(
        &good,
        "format station.comp/1\nmodel M\nserial_number SN0001\ngyro.bias_rad_s 0 0 0\ngyro.bias_sigma_rad_s 1e-8 1e-8 1e-8\n\
         gyro.matrix_row_x 1 0 0\ngyro.matrix_row_y 0 1 0\ngyro.matrix_row_z 0 0 1\n",
    )
    .unwrap();
    let e = run(good.to_str().unwrap());
    assert!(e.contains("never holds still for the 600 s") && e.contains("verify.align_s"), "{e}");
    // Neither --comp nor --no-comp: clap's usage error.
    let o = station().arg("verify").arg(&cap).arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
}
