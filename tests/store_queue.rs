//! A station on the shared store when the server goes away and comes back:
//! what it stores waits in its local queue, survives a restart, and reaches
//! the server in order, exactly once. Also: stations writing at once, and
//! `station store migrate|check`. Each test starts its own throwaway
//! PostgreSQL cluster (`pg_support`).

mod pg_support;
mod report_support;
mod schema_v2;

use std::path::Path;
use std::time::{Duration, Instant};

use pg_support::PgCluster;
use station::config::{Config, StoreKind};
use station::store::{self, FleetStore, NewRun, RunHistory, RunStatus, RunStore, StoreError};

fn config(dir: &Path, station: &str, url: &str) -> Config {
    let mut cfg = Config::default();
    cfg.station.name = Some(station.into());
    cfg.store.kind = StoreKind::Postgres;
    cfg.store.database = dir.join(format!("{station}.db"));
    cfg.store.results_dir = dir.join(format!("results-{station}"));
    cfg.store.url = url.into();
    cfg.store.retry_interval_s = 0.2;
    cfg.store.connect_timeout_s = 1.0;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

fn new_run(serial: &str) -> NewRun {
    NewRun {
        model: "RLG-IMU".into(),
        serial_number: serial.into(),
        stage: "gyro".into(),
        mode: "table".into(),
        config_toml: "[imu]\n".into(),
        config_digest: "ab".repeat(32),
        capture_path: None,
        operator: None,
    }
}

/// Rows a station's outbox put on the server (each applied once).
fn applied_ops(url: &str) -> i64 {
    query_i64(url, "SELECT COUNT(*) FROM applied_ops")
}

fn query_i64(url: &str, sql: &str) -> i64 {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let (client, conn) = tokio_postgres::connect(url, tokio_postgres::NoTls).await.unwrap();
        tokio::spawn(conn);
        client.query_one(sql, &[]).await.unwrap().get::<_, i64>(0)
    })
}

/// Wait for the delivery thread to empty the queue by itself.
fn wait_delivered(s: &dyn RunStore) -> Duration {
    let t0 = Instant::now();
    while s.health().queued > 0 {
        assert!(t0.elapsed() < Duration::from_secs(60), "the queue was not delivered: {:?}", s.health());
        std::thread::sleep(Duration::from_millis(20));
    }
    t0.elapsed()
}

#[test]
fn the_server_stopped_mid_run_gets_the_run_once_in_order_when_back() {
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    let s = store::open_station(&cfg).unwrap();
    let id = s.begin(&new_run("SN1")).unwrap();
    s.flush().unwrap();
    assert_eq!(s.get(id).unwrap().status(), RunStatus::Running);

    server.stop();
    // The station carries on: every write lands locally and waits.
    s.set_capture(id, Path::new("captures/SN1.bin")).unwrap();
    s.set_capture_digest(id, 99, &"0f".repeat(32)).unwrap();
    s.finish(id, &RunStatus::Completed, Some(r#"{"x": 1}"#), None).unwrap();
    let err = s.flush().expect_err("the server is away");
    assert!(matches!(err, StoreError::Unreachable { .. }), "{err}");
    let h = s.health();
    assert_eq!(h.queued, 3, "{h:?}");
    assert!(h.server_error.as_deref().unwrap_or("").contains("unreachable"), "{h:?}");
    assert!(s.list().is_err(), "reads come from the server");

    server.start_again();
    let took = wait_delivered(&*s);
    eprintln!("queue of 3 delivered {took:?} after the server came back (delivery thread, retry every 0.2 s)");
    assert!(s.health().server_error.is_none());
    let rec = s.get(id).unwrap();
    // The last write wins only if the entries went in order.
    assert_eq!(rec.status(), RunStatus::Completed);
    assert_eq!(rec.capture_size, Some(99));
    assert_eq!(rec.result.unwrap()["x"], 1);
    assert_eq!(s.list().unwrap().len(), 1);
    assert_eq!(applied_ops(&cfg.store.url), 4, "begin + 3 queued, each applied once");
}

#[test]
fn a_station_restarted_with_a_full_queue_delivers_it_once() {
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    // Registered once while the server answers.
    drop(store::open_station(&cfg).unwrap());
    server.stop();

    let (a, b) = {
        let s = store::open_station(&cfg).expect("the station opens with the server away");
        let a = s.begin(&new_run("SN1")).unwrap();
        s.finish(a, &RunStatus::Completed, Some("{}"), None).unwrap();
        let b = s.begin(&new_run("SN2")).unwrap();
        assert_eq!(s.health().queued, 3);
        (a, b)
        // The station stops (or dies) with the run b still running.
    };
    let s = store::open_station(&cfg).unwrap();
    assert_eq!(s.health().queued, 3, "the queue survives the restart");
    assert_eq!(s.mark_interrupted().unwrap(), vec![b]);
    let c = s.begin(&new_run("SN3")).unwrap();
    assert!(c > b, "run ids go on from the queue's: {b} then {c}");
    assert_eq!(s.health().queued, 5);

    server.start_again();
    wait_delivered(&*s);
    let runs = s.list().unwrap();
    let ids: Vec<i64> = runs.iter().map(|r| r.id).collect();
    assert_eq!(ids.len(), 3, "{ids:?}");
    assert!(ids.contains(&a) && ids.contains(&b) && ids.contains(&c));
    assert_eq!(s.get(b).unwrap().status(), RunStatus::Interrupted);
    assert_eq!(applied_ops(&cfg.store.url), 5);
}

#[test]
fn an_entry_sent_twice_is_applied_once() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    let s = FleetStore::open(&cfg, "lab-a").unwrap();
    let id = RunStore::begin(&s, &new_run("SN1")).unwrap();
    RunStore::finish(&s, id, &RunStatus::Completed, Some("{}"), None).unwrap();
    // What a crash between the server's commit and the local delete leaves:
    // the entries delivered, and still in the outbox.
    let conn = rusqlite::Connection::open(&cfg.store.database).unwrap();
    conn.execute_batch("CREATE TEMP TABLE keep AS SELECT * FROM outbox").unwrap();
    let n = s.deliver_now().unwrap();
    let left: i64 = conn.query_row("SELECT COUNT(*) FROM outbox", [], |r| r.get(0)).unwrap();
    assert!(n <= 2 && left == 0);
    conn.execute_batch("INSERT INTO outbox SELECT * FROM keep").unwrap();
    assert_eq!(s.health().queued, 2);
    assert_eq!(s.deliver_now().unwrap(), 0, "both already applied");
    assert_eq!(s.health().queued, 0);
    assert_eq!(applied_ops(&cfg.store.url), 2);
    assert_eq!(query_i64(&cfg.store.url, "SELECT COUNT(*) FROM runs"), 1);
    assert_eq!(RunHistory::get(&s, id).unwrap().status(), RunStatus::Completed);
}

#[test]
fn stations_writing_at_once_never_collide() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    const STATIONS: usize = 4;
    const RUNS: usize = 40;
    let cfgs: Vec<Config> = (0..STATIONS).map(|k| config(dir.path(), &format!("lab-{k}"), &server.url())).collect();
    let ids: Vec<Vec<i64>> = std::thread::scope(|sc| {
        let handles: Vec<_> = cfgs
            .iter()
            .map(|cfg| {
                sc.spawn(move || {
                    let s = store::open_station(cfg).unwrap();
                    let mut ids = Vec::new();
                    for i in 0..RUNS {
                        let id = s.begin(&new_run(&format!("SN{i}"))).unwrap();
                        s.finish(id, &RunStatus::Completed, Some("{}"), None).unwrap();
                        ids.push(id);
                    }
                    s.flush().unwrap();
                    ids
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let h = store::open_history(&cfgs[0]).unwrap();
    let runs = h.list().unwrap();
    assert_eq!(runs.len(), STATIONS * RUNS);
    let mut all: Vec<i64> = ids.iter().flatten().copied().collect();
    all.sort();
    all.dedup();
    assert_eq!(all.len(), STATIONS * RUNS, "run ids unique across stations");
    for (k, station_ids) in ids.iter().enumerate() {
        for id in station_ids {
            let r = runs.iter().find(|r| r.id == *id).expect("every run is there");
            assert_eq!(r.station, format!("lab-{k}"));
            assert_eq!(r.status, "completed");
        }
    }
}

#[test]
fn a_second_station_with_the_same_name_is_refused() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let a = config(&dir.path().join("a"), "lab", &server.url());
    let b = config(&dir.path().join("b"), "lab", &server.url());
    drop(store::open_station(&a).unwrap());
    let err = store::open_station(&b).err().expect("two stations, one name");
    assert!(matches!(err, StoreError::NameTaken { .. }), "{err}");
    assert!(err.to_string().contains("[station] name"), "{err}");
}

#[test]
fn a_station_that_never_reached_the_server_says_so() {
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    server.stop();
    let err = store::open_station(&cfg).err().expect("no station number yet");
    assert!(matches!(err, StoreError::NeverRegistered { .. }), "{err}");
    assert!(err.to_string().contains("start it once with the server reachable"), "{err}");
}

fn station_cmd(args: &[&str], config: &Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_station")).args(args).arg("--config").arg(config).output().unwrap()
}

fn write_config(dir: &Path, cfg: &Config) -> std::path::PathBuf {
    let p = dir.join(format!("{}.toml", cfg.station.name.as_deref().unwrap()));
    std::fs::write(&p, cfg.to_toml()).unwrap();
    p
}

#[test]
fn export_by_serial_gives_the_newest_valid_compensation_from_any_station() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let a = config(dir.path(), "lab-a", &server.url());
    let b = config(dir.path(), "lab-b", &server.url());
    let store_run = |cfg: &Config, result: &station::result::CalibrationResult| {
        let s = store::open_station(cfg).unwrap();
        let mut run = new_run(&result.imu.serial_number);
        run.config_toml = Config::default().to_toml();
        let id = s.begin(&run).unwrap();
        s.finish(id, &RunStatus::Completed, Some(&result.to_json_pretty()), None).unwrap();
        s.flush().unwrap();
        std::thread::sleep(Duration::from_millis(5));
        id
    };
    let older = store_run(&a, &report_support::synthetic_run(1));
    let newest_valid = store_run(&b, &report_support::synthetic_run(2));
    let mut bad = report_support::synthetic_run(3);
    bad.gyro.as_mut().unwrap().bias_sigma_deg_h = [0.5; 3];
    let newest = store_run(&a, &bad);
    assert!(older < newest);

    let cfg_a = write_config(dir.path(), &a);
    let by_serial = station_cmd(&["results", "export", "--serial", "SN0001", "--format", "comp"], &cfg_a);
    assert!(by_serial.status.success(), "{}", String::from_utf8_lossy(&by_serial.stderr));
    let by_id = station_cmd(&["results", "export", &newest_valid.to_string(), "--format", "comp"], &cfg_a);
    assert!(by_id.status.success(), "{}", String::from_utf8_lossy(&by_id.stderr));
    assert_eq!(by_serial.stdout, by_id.stdout, "lab-b's run {newest_valid}, the newest within spec");
    let by_older = station_cmd(&["results", "export", &older.to_string(), "--format", "comp"], &cfg_a);
    assert_ne!(by_serial.stdout, by_older.stdout);

    let none = station_cmd(&["results", "export", "--serial", "SN-NONE", "--format", "comp"], &cfg_a);
    assert_eq!(none.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&none.stderr).contains("no completed stage-2 calibration of 'SN-NONE'"));
}

#[test]
fn store_migrate_copies_a_sqlite_history_of_hundreds_of_runs_with_every_field() {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    // A station's history from before the shared store: SQLite.
    let mut cfg = config(dir.path(), "lab-old", &server.url());
    cfg.store.kind = StoreKind::Sqlite;
    const RUNS: i64 = 300;
    {
        let s = store::open_station(&cfg).unwrap();
        for i in 0..RUNS {
            let mut run = new_run(&format!("SN{:03}", i % 17));
            run.stage = if i % 5 == 0 { "accel".into() } else { "gyro".into() };
            run.mode = ["table", "operator", "mixed"][i as usize % 3].into();
            run.config_toml = format!("[imu]\nserial_number = \"SN{i}\"\n# run {i}\n");
            run.config_digest = format!("{i:064x}");
            run.operator = (i % 2 == 0).then(|| format!("Operator {i}"));
            let id = s.begin(&run).unwrap();
            if i % 7 != 0 {
                s.set_capture(id, Path::new(&format!("captures/run{i}.bin"))).unwrap();
                s.set_capture_digest(id, 1000 + i as u64, &format!("{:064x}", i * 31)).unwrap();
            }
            match i % 4 {
                0 => s.finish(id, &RunStatus::Failed(format!("reason \u{1b} {i}")), None, None).unwrap(),
                1 => s.finish(id, &RunStatus::Aborted, None, None).unwrap(),
                2 => {}
                _ => s
                    .finish(
                        id,
                        &RunStatus::Completed,
                        Some(&format!("{{\"v\": {}, \"z\": [1, 2.5e-300]}}", i as f64 / 3.0)),
                        Some(Path::new(&format!("results/r{i}.json"))),
                    )
                    .unwrap(),
            }
        }
        s.save_stage1(&station::store::Stage1Row {
            serial_number: "SN001".into(),
            id: "20260101T000000000Z-abc".into(),
            date: "2026-01-01T00:00:00.000Z".into(),
            station: "lab-old".into(),
            result_json: "{\"accel_stage1\": {}}".into(),
        })
        .unwrap();
    }
    let before = station::store::Store::open_for_station(&cfg.store.database, "lab-old").unwrap().rows().unwrap();
    assert_eq!(before.len(), RUNS as usize);
    assert_eq!(before.iter().filter(|r| r.operator.is_some()).count(), RUNS as usize / 2);

    cfg.store.kind = StoreKind::Postgres;
    let file = write_config(dir.path(), &cfg);
    let out = station_cmd(&["store", "migrate", "--json"], &file);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["runs_copied"], RUNS, "{rep}");
    assert_eq!(rep["stage1_copied"], 1, "{rep}");
    let no = rep["station_no"].as_i64().unwrap();

    let pg = store::PgStore::from_config(&cfg.store).unwrap();
    let after = pg.rows().unwrap();
    assert_eq!(after.len(), RUNS as usize);
    for old in &before {
        let new = after.iter().find(|r| r.id == no * store::RUN_ID_BLOCK + old.id).expect("every run copied");
        let mut expect = old.clone();
        expect.id = new.id;
        assert_eq!(new, &expect, "every field kept, byte for byte");
    }
    assert_eq!(pg.stage1_records("SN001").unwrap().len(), 1);

    // Again: nothing twice.
    let again = station_cmd(&["store", "migrate", "--json"], &file);
    let rep: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!((rep["runs_copied"].as_i64(), rep["runs_present"].as_i64()), (Some(0), Some(RUNS)), "{rep}");
    assert_eq!(pg.rows().unwrap().len(), RUNS as usize);

    // And `store check` says where things stand.
    let check = station_cmd(&["store", "check", "--json"], &file);
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    let c: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(c["server_schema"], store::SCHEMA_VERSION);
    assert_eq!(c["queued"], 0);
}

#[test]
fn store_check_reports_an_unreachable_server_and_the_queue() {
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    {
        let s = store::open_station(&cfg).unwrap();
        server.stop();
        s.begin(&new_run("SN1")).unwrap();
    }
    let out = station_cmd(&["store", "check"], &write_config(dir.path(), &cfg));
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("1 record(s) waiting"), "{text}");
    assert!(text.contains("unreachable"), "{text}");
}

fn pg_batch(url: &str, sql: &str) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let (client, conn) = tokio_postgres::connect(url, tokio_postgres::NoTls).await.unwrap();
        tokio::spawn(conn);
        client.batch_execute(sql).await.unwrap();
    })
}

/// The first column of every row, as text (NULL as None).
fn pg_texts(url: &str, sql: &str) -> Vec<Option<String>> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let (client, conn) = tokio_postgres::connect(url, tokio_postgres::NoTls).await.unwrap();
        tokio::spawn(conn);
        client.query(sql, &[]).await.unwrap().iter().map(|r| r.get::<_, Option<String>>(0)).collect()
    })
}

/// A station upgraded to schema 3 while its shared store was away: the
/// server a schema-2 build left (its own statements, two runs of station
/// number 1) and the station's queue of a schema-2 entry plus new ones. When the
/// server is back, the first delivery migrates it in place, losing nothing:
/// the old rows as they were, the operator column filled from what their
/// results recorded, the old queue entry's run too.
#[test]
fn an_upgraded_station_brings_a_schema_2_server_and_its_queue_along() {
    schema_v2::assert_verbatim();
    let mut server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", &server.url());
    let url = cfg.store.url.clone();
    let result = |op: &str| {
        format!(r#"{{"schema": "station.result/1", "run": {{"station": "lab-a", "mode": "operator"{op}}}}}"#)
    };
    pg_batch(&url, "CREATE TABLE station_schema (version INTEGER NOT NULL); INSERT INTO station_schema VALUES (2)");
    for sql in schema_v2::PG {
        pg_batch(&url, sql);
    }
    let insert = |id: i64, serial: &str, status: &str, result_json: &str| {
        format!(
            "INSERT INTO runs (id, station, model, serial_number, stage, mode, started, ended, status, reason,
                config_toml, config_digest, capture_path, capture_size, capture_sha256, result_path, result_json)
             VALUES ({id}, 'lab-a', 'RLG-IMU', '{serial}', 'gyro', 'operator', '2026-01-0{}T08:00:00.000Z',
                '2026-01-0{}T09:00:00.000Z', '{status}', NULL, '[imu]\n', 'abc', 'captures/{serial}.bin', 77,
                '{}', NULL, '{result_json}');",
            id % 10,
            id % 10,
            "ef".repeat(32)
        )
    };
    pg_batch(
        &url,
        &[
            "INSERT INTO stations (name, uid, registered) VALUES ('lab-a', 'uid-lab-a', '2026-01-01T00:00:00.000Z');",
            &insert(1_000_001, "SN1", "completed", &result(r#", "operator": "A. Smith""#)),
            &insert(1_000_002, "SN2", "completed", &result("")),
            "INSERT INTO stage1_records VALUES ('SN1', '20260101-aaa', '2026-01-01T07:00:00Z', 'lab-a', '{}');
             INSERT INTO applied_ops VALUES (1, 1), (1, 2);",
        ]
        .concat(),
    );
    let snapshot = || {
        [
            "SELECT (to_jsonb(r) - 'operator')::text FROM runs r WHERE id < 1000003 ORDER BY id",
            "SELECT to_jsonb(s)::text FROM stage1_records s ORDER BY serial_number, id",
            "SELECT to_jsonb(s)::text FROM stations s ORDER BY no",
            "SELECT to_jsonb(a)::text FROM applied_ops a WHERE seq <= 2 ORDER BY station_no, seq",
        ]
        .map(|q| pg_texts(&url, q))
    };
    let before = snapshot();
    assert_eq!(before[0].len(), 2);

    // The station as the schema-2 build left it: registered as number 1,
    // with one entry queued while the server was away (no operator field).
    let local = rusqlite::Connection::open(&cfg.store.database).unwrap();
    for sql in schema_v2::SQLITE {
        local.execute_batch(sql).unwrap();
    }
    local.pragma_update(None, "user_version", 2).unwrap();
    let queued = serde_json::json!({
        "op": "run", "id": 1_000_003, "station": "lab-a", "model": "RLG-IMU", "serial_number": "SN3",
        "stage": "gyro", "mode": "operator", "started": "2026-01-03T08:00:00.000Z",
        "ended": "2026-01-03T09:00:00.000Z", "status": "completed", "reason": null, "config_toml": "[imu]\n",
        "config_digest": "abc", "capture_path": null, "capture_size": null, "capture_sha256": null,
        "result_path": null, "result_json": result(r#", "operator": "C. Queued""#),
    });
    local
        .execute(
            "INSERT INTO runs (id, station, model, serial_number, stage, mode, started, ended, status, config_toml,
                config_digest, result_json) VALUES (1000003, 'lab-a', 'RLG-IMU', 'SN3', 'gyro', 'operator',
                '2026-01-03T08:00:00.000Z', '2026-01-03T09:00:00.000Z', 'completed', '[imu]\n', 'abc', ?1)",
            [queued["result_json"].as_str().unwrap()],
        )
        .unwrap();
    // Entries 1 and 2 went to the server before (applied_ops says so).
    local.execute("INSERT INTO outbox (seq, op) VALUES (3, ?1)", [queued.to_string()]).unwrap();
    local
        .execute_batch(
            "INSERT INTO meta VALUES ('station_uid', 'uid-lab-a'), ('station_no', '1'), ('station_name', 'lab-a')",
        )
        .unwrap();
    drop(local);

    server.stop();
    let s = store::open_station(&cfg).expect("the upgraded station opens with the server away");
    let id = s.begin(&NewRun { operator: Some("B. Jones".into()), ..new_run("SN4") }).unwrap();
    s.finish(id, &RunStatus::Completed, Some(&result(r#", "operator": "B. Jones""#)), None).unwrap();
    assert_eq!(s.health().queued, 3);
    server.start_again();
    wait_delivered(&*s);

    let pg = store::PgStore::from_config(&cfg.store).unwrap();
    assert_eq!(pg.schema_version().unwrap(), store::SCHEMA_VERSION, "the delivery migrated the server");
    assert_eq!(snapshot(), before, "every old row as it was");
    let operators = pg_texts(&url, "SELECT operator FROM runs ORDER BY id");
    let name = |n: &str| Some(n.to_string());
    assert_eq!(operators, [name("A. Smith"), None, name("C. Queued"), name("B. Jones")]);
    let list = s.list().unwrap();
    assert_eq!(list.len(), 4);
    assert_eq!(list[0].operator.as_deref(), Some("B. Jones"), "newest first");
    assert_eq!(s.get(1_000_001).unwrap().summary.operator.as_deref(), Some("A. Smith"));
    assert_eq!(applied_ops(&url), 5, "the two old keys and the three queued entries");
}
