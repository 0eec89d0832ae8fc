//! One store suite, two back ends: every test in `suite` runs against the
//! embedded SQLite store and against a PostgreSQL server the test starts
//! itself (`pg_support`: a throwaway cluster on a Unix socket in a temporary
//! directory). Without the PostgreSQL server binaries the postgres half
//! fails saying what to install.

mod pg_support;

use std::path::{Path, PathBuf};

use pg_support::PgCluster;
use station::config::{Config, StoreKind};
use station::store::{self, NewRun, RunStatus, Stage1Row, StoreError};

/// A store to test, with whatever keeps it alive.
struct Backend {
    cfg: Config,
    _dir: tempfile::TempDir,
    _server: Option<PgCluster>,
}

fn config(dir: &Path, station: &str, kind: StoreKind, url: &str) -> Config {
    let mut cfg = Config::default();
    cfg.station.name = Some(station.into());
    cfg.store.kind = kind;
    cfg.store.database = dir.join(format!("{station}.db"));
    cfg.store.results_dir = dir.join("results");
    cfg.store.url = url.into();
    cfg.store.retry_interval_s = 0.2;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

fn sqlite() -> Backend {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", StoreKind::Sqlite, "");
    Backend { cfg, _dir: dir, _server: None }
}

fn postgres() -> Backend {
    let server = PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), "lab-a", StoreKind::Postgres, &server.url());
    Backend { cfg, _dir: dir, _server: Some(server) }
}

fn new_run(serial: &str) -> NewRun {
    NewRun {
        model: "RLG-IMU".into(),
        serial_number: serial.into(),
        stage: "gyro".into(),
        mode: "table".into(),
        config_toml: "[imu]\nserial_number = \"x\"\n".into(),
        config_digest: "ab".repeat(32),
        capture_path: None,
        operator: None,
    }
}

fn stage1_row(serial: &str, id: &str, date: &str) -> Stage1Row {
    Stage1Row {
        serial_number: serial.into(),
        id: id.into(),
        date: date.into(),
        station: "lab-a".into(),
        result_json: format!("{{\"id\": \"{id}\"}}"),
    }
}

/// Every test of the suite, run against one back end.
mod suite {
    use super::*;

    pub fn runs_round_trip(b: &Backend) {
        let s = store::open_station(&b.cfg).unwrap();
        assert_eq!(s.station(), "lab-a");
        let a = s.begin(&new_run("SN1")).unwrap();
        let c = s.begin(&new_run("SN2")).unwrap();
        assert!(c > a, "run ids increase: {a} then {c}");
        s.set_capture(a, Path::new("var/captures/SN1-run.bin")).unwrap();
        s.set_capture_digest(a, 1234, &"cd".repeat(32)).unwrap();
        let result = r#"{"schema": "station.result/1", "x": 1.25}"#;
        s.finish(a, &RunStatus::Completed, Some(result), Some(Path::new("var/results/SN1-run1.json"))).unwrap();
        s.finish(c, &RunStatus::Failed("IMU lost".into()), None, None).unwrap();
        s.flush().unwrap();
        assert_eq!(s.health().queued, 0);

        let list = s.list().unwrap();
        assert_eq!(list.len(), 2);
        assert_eq!(list[0].id, c, "newest first");
        assert!(list.iter().all(|r| r.station == "lab-a"));
        let rec = s.get(a).unwrap();
        assert_eq!(rec.summary.serial_number, "SN1");
        assert_eq!(rec.status(), RunStatus::Completed);
        assert!(rec.summary.ended.is_some());
        assert_eq!(rec.capture_path.as_deref(), Some(Path::new("var/captures/SN1-run.bin")));
        assert_eq!(rec.capture_size, Some(1234));
        assert_eq!(rec.capture_sha256.as_deref(), Some("cd".repeat(32).as_str()));
        assert_eq!(rec.result_path, Some(PathBuf::from("var/results/SN1-run1.json")));
        assert_eq!(rec.result.as_ref().unwrap()["x"], 1.25);
        assert_eq!(rec.config_digest, "ab".repeat(32));
        assert_eq!(s.get(c).unwrap().status(), RunStatus::Failed("IMU lost".into()));
        assert!(matches!(s.get(a + 1000), Err(StoreError::NoSuchRun(_))));
        assert!(matches!(s.finish(a + 1000, &RunStatus::Aborted, None, None), Err(StoreError::NoSuchRun(_))));

        // The same through the readers' door (`station results`).
        let h = store::open_history(&b.cfg).unwrap();
        assert_eq!(h.list().unwrap(), list);
        assert_eq!(h.get(a).unwrap(), rec);
    }

    pub fn cut_off_runs_are_marked_interrupted(b: &Backend) {
        let id = {
            let s = store::open_station(&b.cfg).unwrap();
            s.begin(&new_run("SN1")).unwrap()
            // The station dies here.
        };
        let s = store::open_station(&b.cfg).unwrap();
        assert_eq!(s.mark_interrupted().unwrap(), vec![id]);
        assert!(s.mark_interrupted().unwrap().is_empty());
        s.flush().unwrap();
        assert_eq!(s.get(id).unwrap().status(), RunStatus::Interrupted);
    }

    pub fn stage1_records_newest_last_and_stored_once(b: &Backend) {
        let s = store::open_station(&b.cfg).unwrap();
        s.save_stage1(&stage1_row("SN1", "20260102-bbb", "2026-01-02T00:00:00Z")).unwrap();
        s.save_stage1(&stage1_row("SN1", "20260101-aaa", "2026-01-01T00:00:00Z")).unwrap();
        s.save_stage1(&stage1_row("SN1", "20260101-aaa", "2026-01-01T00:00:00Z")).unwrap();
        s.save_stage1(&stage1_row("SN2", "20260103-ccc", "2026-01-03T00:00:00Z")).unwrap();
        s.flush().unwrap();
        let recs = s.stage1_records("SN1").unwrap();
        let ids: Vec<&str> = recs.iter().map(|r| r.id.as_str()).collect();
        assert_eq!(ids, ["20260101-aaa", "20260102-bbb"]);
        assert_eq!(recs[1], stage1_row("SN1", "20260102-bbb", "2026-01-02T00:00:00Z"));
        assert!(s.stage1_records("SN9").unwrap().is_empty());
    }

    pub fn a_newer_database_is_refused(b: &Backend) {
        drop(store::open_station(&b.cfg).unwrap());
        match b.cfg.store.kind {
            StoreKind::Sqlite => {
                let conn = rusqlite::Connection::open(&b.cfg.store.database).unwrap();
                conn.pragma_update(None, "user_version", store::SCHEMA_VERSION + 1).unwrap();
            }
            StoreKind::Postgres => {
                let pg = store::PgStore::from_config(&b.cfg.store).unwrap();
                assert_eq!(pg.schema_version().unwrap(), store::SCHEMA_VERSION);
                set_server_version(&b.cfg, store::SCHEMA_VERSION + 1);
            }
        }
        let err = store::open_station(&b.cfg).err().expect("a newer database must be refused");
        assert!(matches!(err, StoreError::TooNew { .. } | StoreError::ServerTooNew { .. }), "{err}");
        assert!(err.to_string().contains("upgrade the station"), "{err}");
        let err = store::open_history(&b.cfg).err().expect("readers refuse it too");
        assert!(err.to_string().contains("newer than this station"), "{err}");
    }
}

/// Change the server's schema version behind the station's back.
fn set_server_version(cfg: &Config, v: i64) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let (client, conn) = tokio_postgres::connect(&cfg.store.url, tokio_postgres::NoTls).await.unwrap();
        tokio::spawn(conn);
        client.execute("UPDATE station_schema SET version = $1", &[&(v as i32)]).await.unwrap();
    });
}

macro_rules! both {
    ($($name:ident),*) => {
        mod on_sqlite { $( #[test] fn $name() { super::suite::$name(&super::sqlite()); } )* }
        mod on_postgres { $( #[test] fn $name() { super::suite::$name(&super::postgres()); } )* }
    };
}

both!(
    runs_round_trip,
    cut_off_runs_are_marked_interrupted,
    stage1_records_newest_last_and_stored_once,
    a_newer_database_is_refused
);

#[test]
fn the_password_stays_out_of_the_config_snapshot_and_digest() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path(), "lab-a", StoreKind::Postgres, "host=/run/postgresql dbname=station user=station");
    cfg.store.url = "postgresql://station:hunter2@localhost/station".into();
    let issues = cfg.check();
    assert!(issues.iter().any(|i| i.key == "store.url" && i.reason.contains("password")), "{issues:?}");
    let err = store::PgStore::connect(&cfg.store.url, None, std::time::Duration::from_secs(1)).err().unwrap();
    assert!(err.to_string().contains("password_file or store.password_env"), "{err}");

    cfg.store.url = "host=/run/postgresql dbname=station user=station".into();
    cfg.store.password_env = Some("STATION_TEST_DB_PASSWORD".into());
    let err = cfg.store.password().unwrap_err();
    assert!(err.contains("STATION_TEST_DB_PASSWORD") && err.contains("not set"), "{err}");
    let before = (cfg.to_toml(), cfg.digest());
    std::env::set_var("STATION_TEST_DB_PASSWORD", "s3cret-from-env");
    assert_eq!(cfg.store.password().unwrap().as_deref(), Some("s3cret-from-env"));
    assert_eq!((cfg.to_toml(), cfg.digest()), before, "the value is read, never part of the config");
    assert!(!before.0.contains("s3cret"));

    let file = dir.path().join("db-password");
    std::fs::write(&file, "s3cret-from-file\n").unwrap();
    cfg.store.password_env = None;
    cfg.store.password_file = Some(file);
    assert_eq!(cfg.store.password().unwrap().as_deref(), Some("s3cret-from-file"));
    assert!(!cfg.to_toml().contains("s3cret"));
    cfg.store.password_env = Some("X".into());
    assert!(cfg.check().iter().any(|i| i.key == "store.password_file"), "not both");
}
