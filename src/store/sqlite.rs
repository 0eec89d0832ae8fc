//! The embedded back end: the station's own SQLite database (WAL mode).
//! It is the whole history of a `kind = "sqlite"` station, and the local
//! copy plus outbox of a station on a shared store (`queue`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{params, Connection, ErrorCode, OptionalExtension};

use super::schema::SCHEMA_VERSION;
use super::schema::{recorded_operator, OPERATOR_VERSION, SQLITE_MIGRATIONS};
use super::types::{
    now_rfc3339, NewRun, RunHistory, RunRecord, RunRow, RunStatus, RunStore, RunSummary, Stage1Row, StoreError,
    StoreHealth,
};

/// SQLite's page cache of a connection: what the store's memory is bounded by.
const PAGE_CACHE_KIB: i64 = 256;

/// Runs of station number `k` on a shared store have ids `k * RUN_ID_BLOCK + n`.
pub const RUN_ID_BLOCK: i64 = 1_000_000;

/// The columns of a [`RunSummary`], in its order; [`ROW_COLUMNS`] begins with them.
pub(crate) const SUMMARY_COLUMNS: &str =
    "id, station, model, serial_number, stage, mode, started, ended, status, reason, operator";

const ROW_COLUMNS: &str = "id, station, model, serial_number, stage, mode, started, ended, status, reason, operator,
    config_toml, config_digest, capture_path, capture_size, capture_sha256, result_path, result_json";

pub struct Store {
    conn: Connection,
    path: PathBuf,
    station: String,
    /// `Some(k * RUN_ID_BLOCK)` on a shared store: ids unique across stations.
    id_base: Option<i64>,
}

impl Store {
    /// Open (creating if needed) and migrate the database; runs it records
    /// carry the host name as their station.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        Self::open_for_station(path, &crate::config::host_name())
    }

    /// Open as station `station`: its runs (and any from before the
    /// database knew station names) are recorded as this station's.
    pub fn open_for_station(path: &Path, station: &str) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::Dir { path: dir.to_path_buf(), source })?;
        }
        let conn = Connection::open(path).map_err(|e| classify(path, e))?;
        let store = Self { conn, path: path.to_path_buf(), station: station.to_string(), id_base: None };
        store.conn.busy_timeout(Duration::from_secs(3)).map_err(|e| store.err(e))?;
        // journal_mode returns a row; it is also the first read of the file.
        let _mode: String =
            store.conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)).map_err(|e| store.err(e))?;
        store.conn.pragma_update(None, "synchronous", "NORMAL").map_err(|e| store.err(e))?;
        // A small page cache (SQLite's default is 2000 KiB): the daemon's
        // connection lives for months, and its cache grew by each run's
        // result row (0.1-0.3 MB) until full, the daemon's RSS with it.
        // The file system's cache serves the rare reads. Negative: KiB.
        store.conn.pragma_update(None, "cache_size", -PAGE_CACHE_KIB).map_err(|e| store.err(e))?;
        store.migrate()?;
        // Rows from before schema 2 have no station: this file is one station's.
        store.conn.execute("UPDATE runs SET station = ?1 WHERE station = ''", [station]).map_err(|e| store.err(e))?;
        store
            .conn
            .execute("UPDATE stage1_records SET station = ?1 WHERE station = ''", [station])
            .map_err(|e| store.err(e))?;
        Ok(store)
    }

    /// Open an existing database for reading only (no file is created).
    pub fn open_existing(path: &Path) -> Result<Self, StoreError> {
        if !path.exists() {
            return Err(StoreError::Sqlite {
                path: path.to_path_buf(),
                source: rusqlite::Error::InvalidPath(path.to_path_buf()),
            });
        }
        Self::open(path)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub(crate) fn set_id_base(&mut self, base: Option<i64>) {
        self.id_base = base;
    }

    pub(crate) fn err(&self, e: rusqlite::Error) -> StoreError {
        classify(&self.path, e)
    }

    fn migrate(&self) -> Result<(), StoreError> {
        let version: i64 = self.conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(|e| self.err(e))?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { path: self.path.clone(), found: version });
        }
        for (v, sql) in SQLITE_MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
            let next = v as i64 + 1;
            // Each version whole or not at all.
            self.transaction(|s| {
                s.conn.execute_batch(sql).map_err(|e| s.err(e))?;
                if next == OPERATOR_VERSION {
                    s.fill_recorded_operators()?;
                }
                s.conn.execute_batch(&format!("PRAGMA user_version = {next}")).map_err(|e| s.err(e))
            })?;
            tracing::info!(db = %self.path.display(), version = next, "run database migrated");
        }
        Ok(())
    }

    /// The runs from before the operator column that recorded one in their
    /// result get it in the column too (read a row at a time).
    fn fill_recorded_operators(&self) -> Result<(), StoreError> {
        let mut found = Vec::new();
        {
            let mut stmt = self
                .conn
                .prepare(
                    "SELECT id, result_json FROM runs WHERE operator IS NULL AND result_json LIKE '%\"operator\"%'",
                )
                .map_err(|e| self.err(e))?;
            let mut rows = stmt.query([]).map_err(|e| self.err(e))?;
            while let Some(r) = rows.next().map_err(|e| self.err(e))? {
                let json: String = r.get(1).map_err(|e| self.err(e))?;
                if let Some(name) = recorded_operator(&json) {
                    found.push((r.get::<_, i64>(0).map_err(|e| self.err(e))?, name));
                }
            }
        }
        for (id, name) in &found {
            self.conn
                .execute("UPDATE runs SET operator = ?2 WHERE id = ?1", params![id, name])
                .map_err(|e| self.err(e))?;
        }
        Ok(())
    }

    /// Run `f` in one write transaction (all of it or nothing).
    pub(crate) fn transaction<T>(&self, f: impl FnOnce(&Self) -> Result<T, StoreError>) -> Result<T, StoreError> {
        self.conn.execute_batch("BEGIN IMMEDIATE").map_err(|e| self.err(e))?;
        match f(self) {
            Ok(v) => match self.conn.execute_batch("COMMIT") {
                Ok(()) => Ok(v),
                Err(e) => {
                    let _ = self.conn.execute_batch("ROLLBACK");
                    Err(self.err(e))
                }
            },
            Err(e) => {
                let _ = self.conn.execute_batch("ROLLBACK");
                Err(e)
            }
        }
    }

    /// Runs left `running` by a crash or power loss become `interrupted`.
    /// Returns their ids.
    pub fn mark_interrupted(&self) -> Result<Vec<i64>, StoreError> {
        let ids = self.running_ids()?;
        for id in &ids {
            self.finish(*id, &RunStatus::Interrupted, None, None)?;
            tracing::warn!(
                run = id,
                "run was cut off (crash or power loss): marked interrupted; its capture can be replayed"
            );
        }
        Ok(ids)
    }

    pub(crate) fn running_ids(&self) -> Result<Vec<i64>, StoreError> {
        let mut stmt = self.conn.prepare("SELECT id FROM runs WHERE status = 'running'").map_err(|e| self.err(e))?;
        let ids: Vec<i64> = stmt
            .query_map([], |r| r.get(0))
            .map_err(|e| self.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| self.err(e))?;
        Ok(ids)
    }

    pub fn begin(&self, run: &NewRun) -> Result<i64, StoreError> {
        let id = match self.id_base {
            None => None,
            Some(base) => {
                let last: i64 = self
                    .conn
                    .query_row("SELECT COALESCE(MAX(id % ?1), 0) FROM runs", [RUN_ID_BLOCK], |r| r.get(0))
                    .map_err(|e| self.err(e))?;
                Some(base + last + 1)
            }
        };
        self.conn
            .execute(
                "INSERT INTO runs (id, station, model, serial_number, stage, mode, started, status, config_toml, config_digest, capture_path, operator)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, 'running', ?8, ?9, ?10, ?11)",
                params![
                    id,
                    self.station,
                    run.model,
                    run.serial_number,
                    run.stage,
                    run.mode,
                    now_rfc3339(),
                    run.config_toml,
                    run.config_digest,
                    run.capture_path.as_ref().map(|p| p.to_string_lossy().into_owned()),
                    run.operator,
                ],
            )
            .map_err(|e| self.err(e))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Set the capture path once it is known.
    pub fn set_capture(&self, id: i64, capture: &Path) -> Result<(), StoreError> {
        let n = self
            .conn
            .execute("UPDATE runs SET capture_path = ?2 WHERE id = ?1", params![id, capture.to_string_lossy()])
            .map_err(|e| self.err(e))?;
        if n == 0 {
            return Err(StoreError::NoSuchRun(id));
        }
        Ok(())
    }

    pub fn set_capture_digest(&self, id: i64, size: u64, sha256: &str) -> Result<(), StoreError> {
        let n = self
            .conn
            .execute(
                "UPDATE runs SET capture_size = ?2, capture_sha256 = ?3 WHERE id = ?1",
                params![id, size as i64, sha256],
            )
            .map_err(|e| self.err(e))?;
        if n == 0 {
            return Err(StoreError::NoSuchRun(id));
        }
        Ok(())
    }

    /// End a run: its status, and the result when there is one.
    pub fn finish(
        &self,
        id: i64,
        status: &RunStatus,
        result_json: Option<&str>,
        result_path: Option<&Path>,
    ) -> Result<(), StoreError> {
        let n = self
            .conn
            .execute(
                "UPDATE runs SET status = ?2, reason = ?3, ended = ?4,
                    result_json = COALESCE(?5, result_json), result_path = COALESCE(?6, result_path)
                 WHERE id = ?1",
                params![
                    id,
                    status.name(),
                    status.reason(),
                    now_rfc3339(),
                    result_json,
                    result_path.map(|p| p.to_string_lossy().into_owned()),
                ],
            )
            .map_err(|e| self.err(e))?;
        if n == 0 {
            return Err(StoreError::NoSuchRun(id));
        }
        Ok(())
    }

    /// All runs, newest first (without their results and snapshots).
    pub fn list(&self) -> Result<Vec<RunSummary>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(&format!("SELECT {SUMMARY_COLUMNS} FROM runs ORDER BY started DESC, id DESC"))
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([], |r| {
                Ok(RunSummary {
                    id: r.get(0)?,
                    station: r.get(1)?,
                    model: r.get(2)?,
                    serial_number: r.get(3)?,
                    stage: r.get(4)?,
                    mode: r.get(5)?,
                    started: r.get(6)?,
                    ended: r.get(7)?,
                    status: r.get(8)?,
                    reason: r.get(9)?,
                    operator: r.get(10)?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Every run row as stored, newest first.
    pub fn rows(&self) -> Result<Vec<RunRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(&format!("SELECT {ROW_COLUMNS} FROM runs ORDER BY started DESC, id DESC"))
            .map_err(|e| self.err(e))?;
        let rows = stmt.query_map([], row_from_sql).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    pub fn row(&self, id: i64) -> Result<RunRow, StoreError> {
        self.conn
            .query_row(&format!("SELECT {ROW_COLUMNS} FROM runs WHERE id = ?1"), [id], row_from_sql)
            .optional()
            .map_err(|e| self.err(e))?
            .ok_or(StoreError::NoSuchRun(id))
    }

    pub fn get(&self, id: i64) -> Result<RunRecord, StoreError> {
        Ok(self.row(id)?.record())
    }

    /// Store a stage-1 record (a second copy of the same record changes nothing).
    pub fn save_stage1(&self, rec: &Stage1Row) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO stage1_records (serial_number, id, date, station, result_json) VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (serial_number, id) DO NOTHING",
                params![rec.serial_number, rec.id, rec.date, rec.station, rec.result_json],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn stage1_records(&self, serial: &str) -> Result<Vec<Stage1Row>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT serial_number, id, date, station, result_json FROM stage1_records
                 WHERE serial_number = ?1 ORDER BY date, id",
            )
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([serial], |r| {
                Ok(Stage1Row {
                    serial_number: r.get(0)?,
                    id: r.get(1)?,
                    date: r.get(2)?,
                    station: r.get(3)?,
                    result_json: r.get(4)?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Append one entry to the outbox (inside the caller's transaction).
    pub(crate) fn push_outbox(&self, op_json: &str) -> Result<(), StoreError> {
        self.conn.execute("INSERT INTO outbox (op) VALUES (?1)", [op_json]).map_err(|e| self.err(e))?;
        Ok(())
    }

    /// The oldest `limit` outbox entries: (sequence, op JSON).
    pub(crate) fn outbox_head(&self, limit: usize) -> Result<Vec<(i64, String)>, StoreError> {
        let mut stmt =
            self.conn.prepare("SELECT seq, op FROM outbox ORDER BY seq LIMIT ?1").map_err(|e| self.err(e))?;
        let rows = stmt.query_map([limit as i64], |r| Ok((r.get(0)?, r.get(1)?))).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    pub(crate) fn outbox_drop_through(&self, seq: i64) -> Result<(), StoreError> {
        self.conn.execute("DELETE FROM outbox WHERE seq <= ?1", [seq]).map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn outbox_len(&self) -> Result<u64, StoreError> {
        let n: i64 = self.conn.query_row("SELECT COUNT(*) FROM outbox", [], |r| r.get(0)).map_err(|e| self.err(e))?;
        Ok(n as u64)
    }

    pub(crate) fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()
            .map_err(|e| self.err(e))
    }

    pub(crate) fn set_meta(&self, key: &str, value: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                [key, value],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }
}

impl RunHistory for Store {
    fn describe(&self) -> String {
        self.path.display().to_string()
    }
    fn list(&self) -> Result<Vec<RunSummary>, StoreError> {
        Store::list(self)
    }
    fn get(&self, id: i64) -> Result<RunRecord, StoreError> {
        Store::get(self, id)
    }
    fn stage1_records(&self, serial: &str) -> Result<Vec<Stage1Row>, StoreError> {
        Store::stage1_records(self, serial)
    }
    fn local_database(&self) -> Option<&Path> {
        Some(&self.path)
    }
}

impl RunStore for Store {
    fn station(&self) -> &str {
        &self.station
    }
    fn mark_interrupted(&self) -> Result<Vec<i64>, StoreError> {
        Store::mark_interrupted(self)
    }
    fn begin(&self, run: &NewRun) -> Result<i64, StoreError> {
        Store::begin(self, run)
    }
    fn set_capture(&self, id: i64, capture: &Path) -> Result<(), StoreError> {
        Store::set_capture(self, id, capture)
    }
    fn set_capture_digest(&self, id: i64, size: u64, sha256: &str) -> Result<(), StoreError> {
        Store::set_capture_digest(self, id, size, sha256)
    }
    fn finish(
        &self,
        id: i64,
        status: &RunStatus,
        result_json: Option<&str>,
        result_path: Option<&Path>,
    ) -> Result<(), StoreError> {
        Store::finish(self, id, status, result_json, result_path)
    }
    fn save_stage1(&self, rec: &Stage1Row) -> Result<(), StoreError> {
        Store::save_stage1(self, rec)
    }
    fn health(&self) -> StoreHealth {
        StoreHealth { kind: "sqlite".into(), queued: 0, server_error: None }
    }
}

fn row_from_sql(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRow> {
    Ok(RunRow {
        id: r.get(0)?,
        station: r.get(1)?,
        model: r.get(2)?,
        serial_number: r.get(3)?,
        stage: r.get(4)?,
        mode: r.get(5)?,
        started: r.get(6)?,
        ended: r.get(7)?,
        status: r.get(8)?,
        reason: r.get(9)?,
        operator: r.get(10)?,
        config_toml: r.get(11)?,
        config_digest: r.get(12)?,
        capture_path: r.get(13)?,
        capture_size: r.get(14)?,
        capture_sha256: r.get(15)?,
        result_path: r.get(16)?,
        result_json: r.get(17)?,
    })
}

fn classify(path: &Path, e: rusqlite::Error) -> StoreError {
    let path = path.to_path_buf();
    match e.sqlite_error_code() {
        Some(ErrorCode::NotADatabase | ErrorCode::DatabaseCorrupt) => {
            StoreError::Corrupt { path, message: e.to_string() }
        }
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked) => StoreError::Locked { path },
        _ => StoreError::Sqlite { path, source: e },
    }
}

impl Store {
    /// Units with stage-1 records in this database.
    pub(crate) fn stage1_serials(&self) -> Result<Vec<String>, StoreError> {
        let mut stmt =
            self.conn.prepare("SELECT DISTINCT serial_number FROM stage1_records").map_err(|e| self.err(e))?;
        let rows = stmt.query_map([], |r| r.get(0)).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }
}

#[cfg(test)]
#[test]
fn bundled_sqlite_has_the_2025_security_fixes() {
    // CVE-2025-6965 is fixed in 3.50.2 (CVE-2025-29087 and CVE-2025-3277 in
    // 3.49.1); rusqlite 0.32 bundled 3.46.
    let v = rusqlite::version_number();
    assert!(v >= 3_050_002, "bundled SQLite {} is older than 3.50.2", rusqlite::version());
}
