//! One station per store (issue "A station that never hangs"): a second
//! `station run` on the same store is refused at once, naming the holder's
//! PID and `station ctl start`, without touching the table, the socket or
//! the first run's row; the first run completes untouched.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use station::config::Config;
use station::control::Hub;
use station::daemon::Station;
use station::store::{RunStatus, Store, StoreLock};

#[test]
fn a_second_station_on_the_same_store_is_refused_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.store.database = dir.path().join("station.db");
    let first = Station::open(cfg.clone(), Hub::new().0).unwrap();
    assert!(StoreLock::is_held(&cfg.store.database));
    let e = Station::open(cfg.clone(), Hub::new().0).err().expect("the second station is refused").to_string();
    assert!(e.contains(&format!("pid {}", std::process::id())) && e.contains("station ctl start"), "{e}");
    drop(first);
    assert!(!StoreLock::is_held(&cfg.store.database));
    Station::open(cfg, Hub::new().0).expect("free again once the first is gone");
}

#[test]
fn a_second_station_run_is_refused_while_the_first_completes_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let toml = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/station.toml")).unwrap();
    std::fs::write(dir.path().join("station.toml"), format!("{toml}\n[sim]\nspeedup = 200.0\n")).unwrap();
    let station = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_station"));
        c.current_dir(dir.path()).stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    };
    let first = station().arg("run").spawn().unwrap();
    // Wait until the first holds the store (its run row exists).
    let db = dir.path().join("var/station.db");
    let t0 = Instant::now();
    while !StoreLock::is_held(&db) {
        assert!(t0.elapsed() < Duration::from_secs(30), "the first station never took the store");
        std::thread::sleep(Duration::from_millis(50));
    }
    let t1 = Instant::now();
    let second = station().arg("run").output().unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "{err}");
    assert!(err.contains(&format!("pid {}", first.id())) && err.contains("station ctl start"), "{err}");
    assert!(t1.elapsed() < Duration::from_secs(10), "refused at once, not after {:?}", t1.elapsed());
    assert!(!err.contains("MODE:OFF") && !err.contains("interrupted"), "the second touched something: {err}");

    let out = first.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let store = Store::open(&db).unwrap();
    let runs = store.list().unwrap();
    assert_eq!(runs.len(), 1, "the second station made no run row");
    assert_eq!(store.get(runs[0].id).unwrap().status(), RunStatus::Completed);
}

/// `results list` tells a run whose station died (no lock holder) from a live one.
#[test]
fn results_list_tells_a_cut_off_run_from_a_live_one() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("var/station.db");
    std::fs::create_dir_all(db.parent().unwrap()).unwrap();
    let store = Store::open(&db).unwrap();
    store
        .begin(&station::store::NewRun {
            model: "RLG-IMU".into(),
            serial_number: "SN-CUT".into(),
            stage: "gyro".into(),
            mode: "table".into(),
            config_toml: "[imu]\n".into(),
            config_digest: "abc".into(),
            capture_path: None,
            operator: None,
        })
        .unwrap();
    let list = || {
        let o = Command::new(env!("CARGO_BIN_EXE_station"))
            .current_dir(dir.path())
            .args(["results", "list"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    assert!(list().contains("cut off"), "{}", list());
    let _held = StoreLock::acquire(&db).unwrap();
    let out = list();
    assert!(out.contains("running") && !out.contains("cut off"), "{out}");
}
