//! The run history: migrations, statuses, interrupted runs, bad files.

use station::store::{NewRun, RunStatus, Store, StoreError, SCHEMA_VERSION};

fn new_run(serial: &str) -> NewRun {
    NewRun {
        model: "RLG-IMU".into(),
        serial_number: serial.into(),
        stage: "gyro".into(),
        mode: "table".into(),
        config_toml: "[imu]\n".into(),
        config_digest: "abc".into(),
        capture_path: Some("var/captures/x.bin".into()),
    }
}

#[test]
fn runs_are_kept_with_status_and_result() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("sub/station.db");
    let store = Store::open(&db).unwrap();
    let a = store.begin(&new_run("SN1")).unwrap();
    let b = store.begin(&new_run("SN2")).unwrap();
    store.finish(a, &RunStatus::Completed, Some(r#"{"schema":"station.result/1"}"#), Some("r.json".as_ref())).unwrap();
    store.finish(b, &RunStatus::Failed("table fault".into()), None, None).unwrap();
    drop(store);

    let store = Store::open(&db).unwrap();
    let list = store.list().unwrap();
    assert_eq!(list.iter().map(|r| r.id).collect::<Vec<_>>(), vec![b, a], "newest first");
    let ra = store.get(a).unwrap();
    assert_eq!(ra.status(), RunStatus::Completed);
    assert_eq!(ra.result.unwrap()["schema"], "station.result/1");
    assert!(ra.summary.ended.is_some());
    let rb = store.get(b).unwrap();
    assert_eq!(rb.status(), RunStatus::Failed("table fault".into()));
    let json = serde_json::to_value(&list).unwrap();
    for key in ["id", "serial_number", "stage", "status", "started"] {
        assert!(json[0].get(key).is_some(), "{key} missing in {json}");
    }
    assert!(matches!(store.get(999), Err(StoreError::NoSuchRun(999))));
}

#[test]
fn a_run_left_running_is_marked_interrupted_and_keeps_its_capture() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let id = {
        let store = Store::open(&db).unwrap();
        store.begin(&new_run("SN1")).unwrap()
        // dropped without finish: a crash
    };
    let store = Store::open(&db).unwrap();
    assert_eq!(store.mark_interrupted().unwrap(), vec![id]);
    let r = store.get(id).unwrap();
    assert_eq!(r.status(), RunStatus::Interrupted);
    assert_eq!(r.capture_path.unwrap().to_str(), Some("var/captures/x.bin"));
    assert!(store.mark_interrupted().unwrap().is_empty());
}

#[test]
fn wal_mode_and_schema_version() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    Store::open(&db).unwrap();
    let conn = rusqlite::Connection::open(&db).unwrap();
    let mode: String = conn.query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
    assert_eq!(mode, "wal");
    let v: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
    assert_eq!(v, SCHEMA_VERSION);
    conn.pragma_update(None, "user_version", SCHEMA_VERSION + 1).unwrap();
    drop(conn);
    assert!(matches!(Store::open(&db), Err(StoreError::TooNew { .. })));
}

#[test]
fn a_corrupt_or_locked_database_gets_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    std::fs::write(&db, vec![0x5a; 8192]).unwrap();
    let err = Store::open(&db).err().expect("a garbage file must not open");
    assert!(matches!(err, StoreError::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("move it aside"), "{err}");

    let db = dir.path().join("locked.db");
    Store::open(&db).unwrap();
    let holder = rusqlite::Connection::open(&db).unwrap();
    holder.execute_batch("BEGIN EXCLUSIVE; CREATE TABLE t (x); ").unwrap();
    let store = Store::open(&db);
    let err = match store {
        Err(e) => e,
        Ok(s) => s.begin(&new_run("SN1")).expect_err("an exclusive lock must block writers"),
    };
    assert!(matches!(err, StoreError::Locked { .. }), "{err}");
    assert!(err.to_string().contains("locked"), "{err}");
}
