//! `station run` checks the path before it turns anything: a path that
//! leaves a parameter unobservable is refused, naming the states, unless
//! `--allow-unobservable` is given.

use std::process::Command;

use station::config::Config;

#[test]
fn run_refuses_a_path_that_leaves_scale_factors_unobservable() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.path.steps.truncate(1); // Z up, turns about the vertical only
    let conf = dir.path().join("station.toml");
    std::fs::write(&conf, cfg.to_toml()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_station"))
        .current_dir(dir.path())
        .args(["run", "--config", conf.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "an unobservable path ran: {stderr}");
    assert!(stderr.contains("unobservable") && stderr.contains("dk_x"), "{stderr}");
    assert!(stderr.contains("--allow-unobservable"), "{stderr}");
    // Nothing was started: no run in the store, no capture.
    assert!(!dir.path().join("var/captures").exists());
}
