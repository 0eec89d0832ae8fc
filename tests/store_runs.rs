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
        operator: None,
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

mod schema_v2;

/// Every row of `table` as text (NULL as None), in `order`.
fn dump(conn: &rusqlite::Connection, table: &str, columns: &str, order: &str) -> Vec<Vec<Option<String>>> {
    let n = columns.split(',').count();
    let mut stmt = conn.prepare(&format!("SELECT {columns} FROM {table} ORDER BY {order}")).unwrap();
    let rows = stmt
        .query_map([], |r| {
            (0..n)
                .map(|i| {
                    Ok(match r.get_ref(i)? {
                        rusqlite::types::ValueRef::Null => None,
                        v => Some(format!("{v:?}")),
                    })
                })
                .collect::<rusqlite::Result<Vec<_>>>()
        })
        .unwrap();
    rows.collect::<Result<_, _>>().unwrap()
}

/// A run database written by a schema-2 build (its own statements) is
/// migrated in place when this build opens it: every row of every table as
/// it was, and the new operator column filled from what the runs recorded
/// in their results.
#[test]
fn a_schema_2_database_migrates_in_place_losing_nothing() {
    schema_v2::assert_verbatim();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let old = rusqlite::Connection::open(&db).unwrap();
    for sql in schema_v2::SQLITE {
        old.execute_batch(sql).unwrap();
    }
    old.pragma_update(None, "user_version", 2).unwrap();
    let with_operator =
        r#"{"schema": "station.result/1", "run": {"station": "lab-a", "operator": "A. Smith", "mode": "operator"}}"#;
    // "operator" as a value only: no operator recorded.
    let without = r#"{"schema": "station.result/1", "run": {"station": "lab-a", "mode": "operator"}}"#;
    old.execute_batch(&format!(
        "INSERT INTO runs (model, serial_number, stage, mode, started, ended, status, reason, config_toml, config_digest,
            capture_path, result_path, result_json, station, capture_size, capture_sha256)
         VALUES ('RLG-IMU', 'SN1', 'gyro', 'operator', '2026-01-01T08:00:00.000Z', '2026-01-01T09:00:00.000Z',
            'completed', NULL, '[imu]\n', 'abc', 'var/captures/a.bin', 'var/results/a.json', '{with_operator}',
            'lab-a', 1234, '{sha}');
         INSERT INTO runs (model, serial_number, stage, mode, started, ended, status, reason, config_toml, config_digest,
            capture_path, result_path, result_json, station, capture_size, capture_sha256)
         VALUES ('RLG-IMU', 'SN2', 'gyro', 'operator', '2026-01-02T08:00:00.000Z', '2026-01-02T08:30:00.000Z',
            'failed', 'IMU lost', '[imu]\n', 'abd', NULL, NULL, '{without}', 'lab-a', NULL, NULL);
         INSERT INTO runs (model, serial_number, stage, mode, started, status, config_toml, config_digest, station)
         VALUES ('RLG-IMU', 'SN3', 'accel', 'table', '2026-01-03T08:00:00.000Z', 'running', '[imu]\n', 'abe', 'lab-a');
         INSERT INTO stage1_records VALUES ('SN1', '20260101-aaa', '2026-01-01T07:00:00Z', 'lab-a', '{{\"id\": 1}}');
         INSERT INTO outbox (op) VALUES ('{{\"op\": \"stage1\"}}');
         INSERT INTO meta VALUES ('station_no', '4');",
        sha = "cd".repeat(32)
    ))
    .unwrap();
    let old_runs = "id, model, serial_number, stage, mode, started, ended, status, reason, config_toml, config_digest,
        capture_path, result_path, result_json, station, capture_size, capture_sha256";
    let before = (
        dump(&old, "runs", old_runs, "id"),
        dump(&old, "stage1_records", "serial_number, id, date, station, result_json", "serial_number, id"),
        dump(&old, "outbox", "seq, op", "seq"),
        dump(&old, "meta", "key, value", "key"),
    );
    assert_eq!(before.0.len(), 3);
    drop(old);

    let store = Store::open_for_station(&db, "lab-a").unwrap();
    let conn = rusqlite::Connection::open(&db).unwrap();
    let v: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
    assert_eq!(v, SCHEMA_VERSION);
    let after = (
        dump(&conn, "runs", old_runs, "id"),
        dump(&conn, "stage1_records", "serial_number, id, date, station, result_json", "serial_number, id"),
        dump(&conn, "outbox", "seq, op", "seq"),
        dump(&conn, "meta", "key, value", "key"),
    );
    assert_eq!(after, before, "every row of every table as it was");
    let operators: Vec<Option<String>> = conn
        .prepare("SELECT operator FROM runs ORDER BY id")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(operators, [Some("A. Smith".to_string()), None, None]);

    // Through the store: the list and the record carry it; a new run stores its own.
    let list = store.list().unwrap();
    assert_eq!(list.iter().map(|r| r.operator.as_deref()).collect::<Vec<_>>(), [None, None, Some("A. Smith")]);
    assert_eq!(store.get(1).unwrap().summary.operator.as_deref(), Some("A. Smith"));
    assert_eq!(store.get(2).unwrap().status(), RunStatus::Failed("IMU lost".into()));
    let id = store.begin(&NewRun { operator: Some("B. Jones".into()), ..new_run("SN4") }).unwrap();
    assert_eq!(store.get(id).unwrap().summary.operator.as_deref(), Some("B. Jones"));
    let json = serde_json::to_value(store.list().unwrap()).unwrap();
    assert_eq!(json[0]["operator"], "B. Jones");
    assert!(json[1]["operator"].is_null(), "{json}");
    drop(store);
    // Opening it again migrates nothing twice.
    let store = Store::open_for_station(&db, "lab-a").unwrap();
    assert_eq!(store.list().unwrap().len(), 4);
}
