//! `station noise` through the built binary: a simulated static capture in,
//! the JSON keys, the plots, determinism, and what bad input gets.

use std::path::Path;
use std::process::Command;

fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_station"))
}

fn write_config(dir: &Path, path_toml: &str) -> std::path::PathBuf {
    let cfg = dir.join("station.toml");
    let text = format!(
        "{path_toml}\n[sim]\nseed = 4\n[sim.accel]\nflicker_bias_ug = 5.0\n\
         [noise]\nbootstrap_runs = 40\n[store]\nresults_dir = \"{0}/results\"\ndatabase = \"{0}/station.db\"\n",
        dir.display()
    );
    std::fs::write(&cfg, text).unwrap();
    cfg
}

fn sim(cfg: &Path, out: &Path) {
    let o = station().arg("sim").arg("--config").arg(cfg).arg("--out").arg(out).output().unwrap();
    assert!(o.status.success(), "sim: {}", String::from_utf8_lossy(&o.stderr));
}

const STATIC_6_MIN: &str =
    "[path]\nname = \"static\"\nalign_s = 60\n[[path.steps]]\nname = \"still\"\nsettle_s = 300\n";

#[test]
fn json_keys_plots_and_determinism() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), STATIC_6_MIN);
    let cap = dir.path().join("static.bin");
    sim(&cfg, &cap);
    let run = |out: &Path| {
        let o = station()
            .arg("noise")
            .arg(&cap)
            .arg("--config")
            .arg(&cfg)
            .arg("--json")
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "noise: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let a = run(&dir.path().join("a"));
    let b = run(&dir.path().join("b"));
    assert_eq!(a, b, "same capture and config: identical output");
    let j: serde_json::Value = serde_json::from_str(&a).unwrap();
    for key in ["arw_deg_rth", "vrw_ug_rthz", "gyro_bias_instability_deg_h", "accel_bias_instability_ug"] {
        let v = j[key].as_array().unwrap_or_else(|| panic!("{key} missing: {a}"));
        assert_eq!(v.len(), 3, "{key}");
        let iv = j[format!("{key}_interval")].as_array().unwrap();
        for (x, i) in v.iter().zip(iv) {
            let (x, lo) = (x.as_f64().unwrap(), i[0].as_f64().unwrap());
            // A term a 6-minute record does not find is 0 with [0, upper]; the
            // random walks are always found.
            let found = key.contains("rw_");
            assert!(if found { x > 0.0 } else { x >= 0.0 } && lo <= x, "{key}: {x} [{lo}, ..]");
            if let Some(hi) = i[1].as_f64() {
                assert!(hi >= x, "{key}: {x} above its interval's high end {hi}");
            }
        }
    }
    // 6 minutes are short of the rate random walk: null, not a number.
    assert!(j["gyro_rate_random_walk_deg_h_rth"].is_null());
    assert!(j["still_s"].as_f64().unwrap() > 350.0);
    let vrw = j["vrw_ug_rthz"].as_array().unwrap();
    assert!(vrw.iter().all(|v| (v.as_f64().unwrap() / 10.0 - 1.0).abs() < 0.25), "VRW {vrw:?} against 10 ug/sqrt(Hz)");
    let tau = j["allan"]["gyro"]["averaged"]["tau_s"].as_array().unwrap();
    assert!(tau.len() > 10 && tau[0].as_f64().unwrap() > 0.99);
    for f in ["noise.json", "gyro_allan.svg", "accel_allan.svg"] {
        let p = dir.path().join("a").join(f);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(!text.is_empty(), "{f}");
        if f.ends_with(".svg") {
            assert!(
                text.starts_with("<svg") && text.contains("random walk (-1/2)"),
                "{f} is the log-log plot with its slope lines"
            );
            assert_eq!(text, std::fs::read_to_string(dir.path().join("b").join(f)).unwrap());
        }
    }
    // The text form names the terms and what the record reaches.
    let o = station().arg("noise").arg(&cap).arg("--config").arg(&cfg).output().unwrap();
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("angle random walk (deg/sqrt(h))")
            && text.contains("velocity random walk (ug/sqrt(Hz))")
            && text.contains("gyro bounded angle noise"),
        "{text}"
    );
}

#[test]
fn a_record_without_a_long_enough_still_stretch_is_refused_with_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    // 40 s still, then a turn, then 30 s: nothing reaches min_stretch_s = 60.
    let path = "[path]\nname = \"short\"\nalign_s = 40\n[[path.steps]]\nname = \"turn\"\nsettle_s = 0\n\
                [[path.steps.turns]]\naxis = \"outer\"\ndeg = 180\nrate_deg_s = 20\ndwell_s = 30\n";
    let cfg = write_config(dir.path(), path);
    let cap = dir.path().join("short.bin");
    sim(&cfg, &cap);
    let o = station().arg("noise").arg(&cap).arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no still stretch of at least 60 s") && err.contains("noise.min_stretch_s"), "{err}");
    // Garbage bytes: no frames, so no still data; an error, never a panic.
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, vec![0xA5u8; 100_000]).unwrap();
    let o = station().arg("noise").arg(&junk).arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    let o = station().arg("noise").arg(dir.path().join("missing.bin")).arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.bin"));
}
