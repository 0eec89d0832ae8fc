//! The shared back end: a PostgreSQL server (tokio-postgres with a
//! deadpool connection pool). The station calls its store from synchronous
//! code, so the handle owns a small tokio runtime of its own: each call is
//! spawned there and waited for on a channel, which works from plain
//! threads and from inside the daemon's runtime alike.

use std::future::Future;
use std::str::FromStr;
use std::time::Duration;

use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime};
use tokio_postgres::NoTls;

use super::schema::SCHEMA_VERSION;
use super::schema::{recorded_operator, OPERATOR_VERSION, PG_MIGRATIONS};
use super::sqlite::SUMMARY_COLUMNS;
use super::types::{now_rfc3339, Op, RunHistory, RunRecord, RunRow, RunSummary, Stage1Row, StoreError};
use crate::config::StoreConfig;

/// No single call to the server waits longer than this (a server that went
/// silent mid-query must not hold a run).
const CALL_TIMEOUT: Duration = Duration::from_secs(20);

const ROW_COLUMNS: &str = "id, station, model, serial_number, stage, mode, started, ended, status, reason, operator,
    config_toml, config_digest, capture_path, capture_size, capture_sha256, result_path, result_json";

pub struct PgStore {
    rt: Option<tokio::runtime::Runtime>,
    pool: Pool,
    /// The server as messages show it (never the password).
    target: String,
}

impl Drop for PgStore {
    fn drop(&mut self) {
        // Dropping a runtime blocks, which is refused inside another runtime.
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }
}

impl PgStore {
    /// From `[store]`: `url`, the password from `password_file` or the
    /// variable named by `password_env`, `connect_timeout_s`.
    pub fn from_config(cfg: &StoreConfig) -> Result<Self, StoreError> {
        let password = cfg.password().map_err(StoreError::Config)?;
        Self::connect(&cfg.url, password, Duration::from_secs_f64(cfg.connect_timeout_s))
    }

    /// A pool for `url` (a `postgresql://` URL or `key=value` pairs); no
    /// connection is made yet.
    pub fn connect(url: &str, password: Option<String>, connect_timeout: Duration) -> Result<Self, StoreError> {
        let mut pg = tokio_postgres::Config::from_str(url)
            .map_err(|e| StoreError::Config(format!("store.url is not a PostgreSQL connection string: {e}")))?;
        if pg.get_password().is_some() {
            return Err(StoreError::Config(
                "store.url must not hold the password (it would be in the config snapshot); use store.password_file or store.password_env".into(),
            ));
        }
        if let Some(p) = password {
            pg.password(p);
        }
        pg.connect_timeout(connect_timeout);
        pg.application_name("station");
        let target = describe(&pg);
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("store-postgres")
            .enable_all()
            .build()
            .map_err(|e| StoreError::Server {
                target: target.clone(),
                message: format!("cannot start its runtime: {e}"),
            })?;
        let mgr = Manager::from_config(pg, NoTls, ManagerConfig { recycling_method: RecyclingMethod::Fast });
        let pool = {
            let _guard = rt.enter();
            Pool::builder(mgr)
                .max_size(4)
                .runtime(Runtime::Tokio1)
                .create_timeout(Some(connect_timeout))
                .wait_timeout(Some(CALL_TIMEOUT))
                .recycle_timeout(Some(connect_timeout))
                .build()
                .map_err(|e| StoreError::Config(format!("store.url: {e}")))?
        };
        Ok(Self { rt: Some(rt), pool, target })
    }

    pub fn target(&self) -> &str {
        &self.target
    }

    /// Run one call on the store's runtime and wait for it.
    fn call<T: Send + 'static>(
        &self,
        f: impl FnOnce(Pool, String) -> std::pin::Pin<Box<dyn Future<Output = Result<T, StoreError>> + Send>>,
    ) -> Result<T, StoreError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let target = self.target.clone();
        let fut = f(self.pool.clone(), target.clone());
        let rt = self.rt.as_ref().expect("the runtime lives as long as the store");
        rt.spawn(async move {
            let out = match tokio::time::timeout(CALL_TIMEOUT, fut).await {
                Ok(r) => r,
                Err(_) => Err(StoreError::Unreachable {
                    target,
                    message: format!("no answer within {} s", CALL_TIMEOUT.as_secs()),
                }),
            };
            let _ = tx.send(out);
        });
        rx.recv().unwrap_or_else(|_| {
            Err(StoreError::Server { target: self.target.clone(), message: "the store's worker stopped".into() })
        })
    }

    /// Bring the server's schema to this build's version (under an advisory
    /// lock: two stations starting together migrate once). Refuses a newer one.
    pub fn migrate(&self) -> Result<i64, StoreError> {
        self.call(|pool, target| {
            Box::pin(async move {
                let mut client = get(&pool, &target).await?;
                let tx = client.transaction().await.map_err(|e| pg_err(&target, e))?;
                let version = migrate_in(&tx, &target).await?;
                tx.commit().await.map_err(|e| pg_err(&target, e))?;
                Ok(version)
            })
        })
    }

    /// The server's schema version without changing it (0: none yet).
    pub fn schema_version(&self) -> Result<i64, StoreError> {
        self.call(|pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                let exists = client
                    .query_one("SELECT to_regclass('station_schema') IS NOT NULL", &[])
                    .await
                    .map_err(|e| pg_err(&target, e))?
                    .get::<_, bool>(0);
                if !exists {
                    return Ok(0);
                }
                let rows =
                    client.query("SELECT version FROM station_schema", &[]).await.map_err(|e| pg_err(&target, e))?;
                Ok(rows.first().map(|r| r.get::<_, i32>(0) as i64).unwrap_or(0))
            })
        })
    }

    /// For readers: the schema brought up to date, or refused when newer.
    pub fn check_version(&self) -> Result<(), StoreError> {
        self.migrate().map(|_| ())
    }

    /// This station's number in the fleet (its run ids' block), registering
    /// the name on first contact. `uid` tells this station from another
    /// one that was given the same name.
    pub fn register_station(&self, name: &str, uid: &str) -> Result<i64, StoreError> {
        let (name, uid) = (name.to_string(), uid.to_string());
        self.call(move |pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                client
                    .execute(
                        "INSERT INTO stations (name, uid, registered) VALUES ($1, $2, $3) ON CONFLICT (name) DO NOTHING",
                        &[&name, &uid, &now_rfc3339()],
                    )
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                let row = client
                    .query_one("SELECT no, uid, registered FROM stations WHERE name = $1", &[&name])
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                let (no, known_uid, since): (i32, String, String) = (row.get(0), row.get(1), row.get(2));
                if known_uid != uid {
                    return Err(StoreError::NameTaken { name, since });
                }
                Ok(no as i64)
            })
        })
    }

    /// Apply a batch of outbox entries of station `station_no` in one
    /// transaction, in order; an entry already applied (its key
    /// `(station_no, seq)` is recorded) is skipped. Returns how many were new.
    pub(crate) fn deliver(&self, station_no: i64, batch: Vec<(i64, Op)>) -> Result<usize, StoreError> {
        self.call(move |pool, target| {
            Box::pin(async move {
                let mut client = get(&pool, &target).await?;
                let tx = client.transaction().await.map_err(|e| pg_err(&target, e))?;
                let version: i32 = tx
                    .query_one("SELECT version FROM station_schema", &[])
                    .await
                    .map_err(|e| pg_err(&target, e))?
                    .get(0);
                if version as i64 > SCHEMA_VERSION {
                    return Err(StoreError::ServerTooNew { target, found: version as i64 });
                }
                // An older server (this station was upgraded while it was
                // away): brought up to date first, or the rows would not fit.
                if (version as i64) < SCHEMA_VERSION {
                    migrate_in(&tx, &target).await?;
                }
                let mark = tx
                    .prepare("INSERT INTO applied_ops (station_no, seq) VALUES ($1, $2) ON CONFLICT DO NOTHING")
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                let upsert = tx.prepare(UPSERT_RUN).await.map_err(|e| pg_err(&target, e))?;
                let stage1 = tx.prepare(INSERT_STAGE1).await.map_err(|e| pg_err(&target, e))?;
                let no = station_no as i32;
                let mut fresh = 0;
                for (seq, op) in &batch {
                    if tx.execute(&mark, &[&no, seq]).await.map_err(|e| pg_err(&target, e))? == 0 {
                        continue;
                    }
                    fresh += 1;
                    match op {
                        Op::Run(r) => {
                            tx.execute(&upsert, &run_params(r)).await.map_err(|e| pg_err(&target, e))?;
                        }
                        Op::Stage1(s) => {
                            tx.execute(&stage1, &[&s.serial_number, &s.id, &s.date, &s.station, &s.result_json])
                                .await
                                .map_err(|e| pg_err(&target, e))?;
                        }
                    }
                }
                tx.commit().await.map_err(|e| pg_err(&target, e))?;
                Ok(fresh)
            })
        })
    }

    /// `store migrate`: insert runs the server does not have; returns how many.
    pub(crate) fn insert_runs_if_absent(&self, rows: Vec<RunRow>) -> Result<usize, StoreError> {
        self.call(move |pool, target| {
            Box::pin(async move {
                let mut client = get(&pool, &target).await?;
                let tx = client.transaction().await.map_err(|e| pg_err(&target, e))?;
                let sql = format!("{INSERT_RUN} ON CONFLICT (id) DO NOTHING");
                let stmt = tx.prepare(&sql).await.map_err(|e| pg_err(&target, e))?;
                let mut n = 0;
                for r in &rows {
                    n += tx.execute(&stmt, &run_params(r)).await.map_err(|e| pg_err(&target, e))? as usize;
                }
                tx.commit().await.map_err(|e| pg_err(&target, e))?;
                Ok(n)
            })
        })
    }

    pub(crate) fn insert_stage1_if_absent(&self, rows: Vec<Stage1Row>) -> Result<usize, StoreError> {
        self.call(move |pool, target| {
            Box::pin(async move {
                let mut client = get(&pool, &target).await?;
                let tx = client.transaction().await.map_err(|e| pg_err(&target, e))?;
                let stmt = tx.prepare(INSERT_STAGE1).await.map_err(|e| pg_err(&target, e))?;
                let mut n = 0;
                for s in &rows {
                    n += tx
                        .execute(&stmt, &[&s.serial_number, &s.id, &s.date, &s.station, &s.result_json])
                        .await
                        .map_err(|e| pg_err(&target, e))? as usize;
                }
                tx.commit().await.map_err(|e| pg_err(&target, e))?;
                Ok(n)
            })
        })
    }

    /// Every run row as stored, newest first.
    pub fn rows(&self) -> Result<Vec<RunRow>, StoreError> {
        self.call(|pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                let rows = client
                    .query(&format!("SELECT {ROW_COLUMNS} FROM runs ORDER BY started DESC, id DESC"), &[])
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                Ok(rows.iter().map(row_from_pg).collect())
            })
        })
    }

    pub fn row(&self, id: i64) -> Result<RunRow, StoreError> {
        self.call(move |pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                let rows = client
                    .query(&format!("SELECT {ROW_COLUMNS} FROM runs WHERE id = $1"), &[&id])
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                rows.first().map(row_from_pg).ok_or(StoreError::NoSuchRun(id))
            })
        })
    }
}

impl RunHistory for PgStore {
    fn describe(&self) -> String {
        format!("the shared store ({})", self.target)
    }
    fn list(&self) -> Result<Vec<RunSummary>, StoreError> {
        self.call(|pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                let sql = format!("SELECT {SUMMARY_COLUMNS} FROM runs ORDER BY started DESC, id DESC");
                let rows = client.query(&sql, &[]).await.map_err(|e| pg_err(&target, e))?;
                Ok(rows
                    .iter()
                    .map(|r| RunSummary {
                        id: r.get(0),
                        station: r.get(1),
                        model: r.get(2),
                        serial_number: r.get(3),
                        stage: r.get(4),
                        mode: r.get(5),
                        started: r.get(6),
                        ended: r.get(7),
                        status: r.get(8),
                        reason: r.get(9),
                        operator: r.get(10),
                    })
                    .collect())
            })
        })
    }
    fn get(&self, id: i64) -> Result<RunRecord, StoreError> {
        Ok(self.row(id)?.record())
    }
    fn stage1_records(&self, serial: &str) -> Result<Vec<Stage1Row>, StoreError> {
        let serial = serial.to_string();
        self.call(move |pool, target| {
            Box::pin(async move {
                let client = get(&pool, &target).await?;
                let rows = client
                    .query(
                        "SELECT serial_number, id, date, station, result_json FROM stage1_records
                         WHERE serial_number = $1 ORDER BY date, id",
                        &[&serial],
                    )
                    .await
                    .map_err(|e| pg_err(&target, e))?;
                Ok(rows
                    .iter()
                    .map(|r| Stage1Row {
                        serial_number: r.get(0),
                        id: r.get(1),
                        date: r.get(2),
                        station: r.get(3),
                        result_json: r.get(4),
                    })
                    .collect())
            })
        })
    }
}

/// The schema brought to this build's version inside `tx` (under an
/// advisory lock held until it ends); returns the version it is now at.
async fn migrate_in(tx: &tokio_postgres::Transaction<'_>, target: &str) -> Result<i64, StoreError> {
    tx.batch_execute(
        "SELECT pg_advisory_xact_lock(7216016);
         CREATE TABLE IF NOT EXISTS station_schema (version INTEGER NOT NULL)",
    )
    .await
    .map_err(|e| pg_err(target, e))?;
    let rows = tx.query("SELECT version FROM station_schema", &[]).await.map_err(|e| pg_err(target, e))?;
    let version = match rows.first() {
        Some(r) => r.get::<_, i32>(0) as i64,
        None => {
            tx.execute("INSERT INTO station_schema (version) VALUES (0)", &[]).await.map_err(|e| pg_err(target, e))?;
            0
        }
    };
    if version > SCHEMA_VERSION {
        return Err(StoreError::ServerTooNew { target: target.to_string(), found: version });
    }
    for (v, sql) in PG_MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
        tx.batch_execute(sql).await.map_err(|e| pg_err(target, e))?;
        if v as i64 + 1 == OPERATOR_VERSION {
            fill_recorded_operators(tx, target).await?;
        }
        tx.execute("UPDATE station_schema SET version = $1", &[&(v as i32 + 1)])
            .await
            .map_err(|e| pg_err(target, e))?;
        tracing::info!(server = %target, version = v + 1, "shared store migrated");
    }
    Ok(SCHEMA_VERSION.max(version))
}

/// The runs from before the operator column that recorded one in their
/// result get it in the column too (a hundred results at a time in memory).
async fn fill_recorded_operators(tx: &tokio_postgres::Transaction<'_>, target: &str) -> Result<(), StoreError> {
    let mut after = i64::MIN;
    loop {
        let rows = tx
            .query(
                "SELECT id, result_json FROM runs WHERE id > $1 AND operator IS NULL
                 AND result_json LIKE '%\"operator\"%' ORDER BY id LIMIT 100",
                &[&after],
            )
            .await
            .map_err(|e| pg_err(target, e))?;
        let Some(last) = rows.last() else { return Ok(()) };
        after = last.get(0);
        for r in &rows {
            if let Some(name) = recorded_operator(r.get(1)) {
                tx.execute("UPDATE runs SET operator = $2 WHERE id = $1", &[&r.get::<_, i64>(0), &name])
                    .await
                    .map_err(|e| pg_err(target, e))?;
            }
        }
    }
}

const INSERT_RUN: &str = "INSERT INTO runs (id, station, model, serial_number, stage, mode, started, ended, status,
    reason, config_toml, config_digest, capture_path, capture_size, capture_sha256, result_path, result_json, operator)
    VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, $18)";

/// A run's row as it is now on the station (each station writes only its own runs).
const UPSERT_RUN: &str = "INSERT INTO runs (id, station, model, serial_number, stage, mode, started, ended, status,
    reason, config_toml, config_digest, capture_path, capture_size, capture_sha256, result_path, result_json, operator)
    VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, $18)
    ON CONFLICT (id) DO UPDATE SET station = EXCLUDED.station, model = EXCLUDED.model,
    serial_number = EXCLUDED.serial_number, stage = EXCLUDED.stage, mode = EXCLUDED.mode,
    started = EXCLUDED.started, ended = EXCLUDED.ended, status = EXCLUDED.status, reason = EXCLUDED.reason,
    config_toml = EXCLUDED.config_toml, config_digest = EXCLUDED.config_digest,
    capture_path = EXCLUDED.capture_path, capture_size = EXCLUDED.capture_size,
    capture_sha256 = EXCLUDED.capture_sha256, result_path = EXCLUDED.result_path,
    result_json = EXCLUDED.result_json, operator = COALESCE(EXCLUDED.operator, runs.operator)";

const INSERT_STAGE1: &str = "INSERT INTO stage1_records (serial_number, id, date, station, result_json)
    VALUES ($1, $2, $3, $4, $5) ON CONFLICT (serial_number, id) DO NOTHING";

fn run_params(r: &RunRow) -> [&(dyn tokio_postgres::types::ToSql + Sync); 18] {
    [
        &r.id,
        &r.station,
        &r.model,
        &r.serial_number,
        &r.stage,
        &r.mode,
        &r.started,
        &r.ended,
        &r.status,
        &r.reason,
        &r.config_toml,
        &r.config_digest,
        &r.capture_path,
        &r.capture_size,
        &r.capture_sha256,
        &r.result_path,
        &r.result_json,
        &r.operator,
    ]
}

fn row_from_pg(r: &tokio_postgres::Row) -> RunRow {
    RunRow {
        id: r.get(0),
        station: r.get(1),
        model: r.get(2),
        serial_number: r.get(3),
        stage: r.get(4),
        mode: r.get(5),
        started: r.get(6),
        ended: r.get(7),
        status: r.get(8),
        reason: r.get(9),
        operator: r.get(10),
        config_toml: r.get(11),
        config_digest: r.get(12),
        capture_path: r.get(13),
        capture_size: r.get(14),
        capture_sha256: r.get(15),
        result_path: r.get(16),
        result_json: r.get(17),
    }
}

async fn get(pool: &Pool, target: &str) -> Result<deadpool_postgres::Object, StoreError> {
    pool.get().await.map_err(|e| {
        let message = match &e {
            deadpool_postgres::PoolError::Backend(b) => chain(b),
            other => chain(other),
        };
        StoreError::Unreachable { target: target.to_string(), message }
    })
}

/// An error and its causes on one line.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let t = c.to_string();
        if !s.contains(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cur = c.source();
    }
    s
}

fn pg_err(target: &str, e: tokio_postgres::Error) -> StoreError {
    let target = target.to_string();
    match e.as_db_error() {
        Some(db) => StoreError::Server { target, message: format!("{} ({})", db.message(), db.code().code()) },
        None => StoreError::Unreachable { target, message: chain(&e) },
    }
}

/// The server as `host=... port=... dbname=... user=...`.
fn describe(pg: &tokio_postgres::Config) -> String {
    use tokio_postgres::config::Host;
    let hosts: Vec<String> = pg
        .get_hosts()
        .iter()
        .map(|h| match h {
            Host::Tcp(s) => s.clone(),
            Host::Unix(p) => p.display().to_string(),
        })
        .collect();
    let mut s = format!("host={}", if hosts.is_empty() { "localhost".into() } else { hosts.join(",") });
    if let Some(p) = pg.get_ports().first() {
        s += &format!(" port={p}");
    }
    if let Some(d) = pg.get_dbname() {
        s += &format!(" dbname={d}");
    }
    if let Some(u) = pg.get_user() {
        s += &format!(" user={u}");
    }
    s
}
