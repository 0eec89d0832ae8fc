//! The run history: runs and results in SQLite (WAL mode).
//!
//! One row per run: unit, stage, mode, start and end (RFC 3339, UTC), status
//! (running, completed, failed with a reason, aborted, interrupted), the
//! config snapshot and digest, the raw capture's path and the result JSON.
//! A run still `running` when the store is opened by the daemon was cut off
//! by a crash or power loss: [`Store::mark_interrupted`] marks it, and its
//! capture stays on disk to be replayed.

mod lock;

pub use lock::{lock_path, LockError, StoreLock};

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use rusqlite::{params, Connection, ErrorCode, OptionalExtension};
use serde::Serialize;

/// The schema version this build writes (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i64 = 1;

/// Each entry migrates from version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &["CREATE TABLE runs (
        id            INTEGER PRIMARY KEY AUTOINCREMENT,
        model         TEXT NOT NULL,
        serial_number TEXT NOT NULL,
        stage         TEXT NOT NULL,
        mode          TEXT NOT NULL,
        started       TEXT NOT NULL,
        ended         TEXT,
        status        TEXT NOT NULL,
        reason        TEXT,
        config_toml   TEXT NOT NULL,
        config_digest TEXT NOT NULL,
        capture_path  TEXT,
        result_path   TEXT,
        result_json   TEXT
    );
    CREATE INDEX runs_serial ON runs (serial_number, started);"];

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(
        "cannot create the directory for the run database {path}: {source}; check store.database and the permissions"
    )]
    Dir { path: PathBuf, source: std::io::Error },
    #[error("run database {path} is not a station database or is damaged ({message}); move it aside and start again (the raw captures are kept and can be replayed)")]
    Corrupt { path: PathBuf, message: String },
    #[error("run database {path} is locked by another process (is a `station daemon` or another `station run` using it?); stop it or point store.database elsewhere")]
    Locked { path: PathBuf },
    #[error("run database {path} has schema version {found}, newer than this station understands ({SCHEMA_VERSION}); upgrade the station")]
    TooNew { path: PathBuf, found: i64 },
    #[error("run database {path}: {source}")]
    Sqlite { path: PathBuf, source: rusqlite::Error },
    #[error("no run {0} in the run database; `station results list` shows the runs")]
    NoSuchRun(i64),
}

/// Where a run ended up.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "status", content = "reason", rename_all = "snake_case")]
pub enum RunStatus {
    Running,
    Completed,
    Failed(String),
    Aborted,
    Interrupted,
}

impl RunStatus {
    pub fn name(&self) -> &'static str {
        match self {
            RunStatus::Running => "running",
            RunStatus::Completed => "completed",
            RunStatus::Failed(_) => "failed",
            RunStatus::Aborted => "aborted",
            RunStatus::Interrupted => "interrupted",
        }
    }

    pub fn reason(&self) -> Option<&str> {
        match self {
            RunStatus::Failed(r) => Some(r),
            _ => None,
        }
    }

    fn from_db(status: &str, reason: Option<String>) -> Self {
        match status {
            "running" => RunStatus::Running,
            "completed" => RunStatus::Completed,
            "aborted" => RunStatus::Aborted,
            "interrupted" => RunStatus::Interrupted,
            _ => RunStatus::Failed(reason.unwrap_or_else(|| format!("unknown status '{status}'"))),
        }
    }
}

impl fmt::Display for RunStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunStatus::Failed(r) => write!(f, "failed: {r}"),
            s => f.write_str(s.name()),
        }
    }
}

/// What is known when a run starts.
#[derive(Debug, Clone)]
pub struct NewRun {
    pub model: String,
    pub serial_number: String,
    /// "gyro" (stage 2) or "accel" (stage 1).
    pub stage: String,
    /// "table", "operator" or "mixed".
    pub mode: String,
    pub config_toml: String,
    pub config_digest: String,
    pub capture_path: Option<PathBuf>,
}

/// One row of `station results list`.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub id: i64,
    pub model: String,
    pub serial_number: String,
    pub stage: String,
    pub mode: String,
    pub status: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub started: String,
    pub ended: Option<String>,
}

/// A whole run.
#[derive(Debug, Clone, Serialize)]
pub struct RunRecord {
    #[serde(flatten)]
    pub summary: RunSummary,
    pub config_digest: String,
    pub config_toml: String,
    pub capture_path: Option<PathBuf>,
    pub result_path: Option<PathBuf>,
    /// The ICD result file, when the run produced one.
    pub result: Option<serde_json::Value>,
}

impl RunRecord {
    pub fn status(&self) -> RunStatus {
        RunStatus::from_db(&self.summary.status, self.summary.reason.clone())
    }
}

/// Now, RFC 3339 UTC with milliseconds.
pub fn now_rfc3339() -> String {
    humantime::format_rfc3339_millis(SystemTime::now()).to_string()
}

pub struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Open (creating if needed) and migrate the database.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::Dir { path: dir.to_path_buf(), source })?;
        }
        let conn = Connection::open(path).map_err(|e| classify(path, e))?;
        let store = Self { conn, path: path.to_path_buf() };
        store.conn.busy_timeout(Duration::from_secs(3)).map_err(|e| store.err(e))?;
        // journal_mode returns a row; it is also the first read of the file.
        let _mode: String =
            store.conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)).map_err(|e| store.err(e))?;
        store.conn.pragma_update(None, "synchronous", "NORMAL").map_err(|e| store.err(e))?;
        store.migrate()?;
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

    fn err(&self, e: rusqlite::Error) -> StoreError {
        classify(&self.path, e)
    }

    fn migrate(&self) -> Result<(), StoreError> {
        let version: i64 = self.conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(|e| self.err(e))?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { path: self.path.clone(), found: version });
        }
        for (v, sql) in MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
            let next = v as i64 + 1;
            let batch = format!("BEGIN IMMEDIATE; {sql}; PRAGMA user_version = {next}; COMMIT;");
            if let Err(e) = self.conn.execute_batch(&batch) {
                let _ = self.conn.execute_batch("ROLLBACK");
                return Err(self.err(e));
            }
            tracing::info!(db = %self.path.display(), version = next, "run database migrated");
        }
        Ok(())
    }

    /// Runs left `running` by a crash or power loss become `interrupted`.
    /// Returns their ids.
    pub fn mark_interrupted(&self) -> Result<Vec<i64>, StoreError> {
        let mut stmt = self.conn.prepare("SELECT id FROM runs WHERE status = 'running'").map_err(|e| self.err(e))?;
        let ids: Vec<i64> = stmt
            .query_map([], |r| r.get(0))
            .map_err(|e| self.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| self.err(e))?;
        for id in &ids {
            self.finish(*id, &RunStatus::Interrupted, None, None)?;
            tracing::warn!(
                run = id,
                "run was cut off (crash or power loss): marked interrupted; its capture can be replayed"
            );
        }
        Ok(ids)
    }

    pub fn begin(&self, run: &NewRun) -> Result<i64, StoreError> {
        self.conn
            .execute(
                "INSERT INTO runs (model, serial_number, stage, mode, started, status, config_toml, config_digest, capture_path)
                 VALUES (?1, ?2, ?3, ?4, ?5, 'running', ?6, ?7, ?8)",
                params![
                    run.model,
                    run.serial_number,
                    run.stage,
                    run.mode,
                    now_rfc3339(),
                    run.config_toml,
                    run.config_digest,
                    run.capture_path.as_ref().map(|p| p.to_string_lossy().into_owned()),
                ],
            )
            .map_err(|e| self.err(e))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Set the capture path once it is known.
    pub fn set_capture(&self, id: i64, capture: &Path) -> Result<(), StoreError> {
        self.conn
            .execute("UPDATE runs SET capture_path = ?2 WHERE id = ?1", params![id, capture.to_string_lossy()])
            .map_err(|e| self.err(e))?;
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

    /// All runs, newest first.
    pub fn list(&self) -> Result<Vec<RunSummary>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, model, serial_number, stage, mode, status, reason, started, ended
                 FROM runs ORDER BY started DESC, id DESC",
            )
            .map_err(|e| self.err(e))?;
        let rows = stmt.query_map([], summary_from_row).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    pub fn get(&self, id: i64) -> Result<RunRecord, StoreError> {
        let row = self
            .conn
            .query_row(
                "SELECT id, model, serial_number, stage, mode, status, reason, started, ended,
                        config_digest, config_toml, capture_path, result_path, result_json
                 FROM runs WHERE id = ?1",
                [id],
                |r| {
                    let summary = summary_from_row(r)?;
                    let result_json: Option<String> = r.get(13)?;
                    Ok(RunRecord {
                        summary,
                        config_digest: r.get(9)?,
                        config_toml: r.get(10)?,
                        capture_path: r.get::<_, Option<String>>(11)?.map(PathBuf::from),
                        result_path: r.get::<_, Option<String>>(12)?.map(PathBuf::from),
                        result: result_json.and_then(|s| serde_json::from_str(&s).ok()),
                    })
                },
            )
            .optional()
            .map_err(|e| self.err(e))?;
        row.ok_or(StoreError::NoSuchRun(id))
    }
}

fn summary_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunSummary> {
    Ok(RunSummary {
        id: r.get(0)?,
        model: r.get(1)?,
        serial_number: r.get(2)?,
        stage: r.get(3)?,
        mode: r.get(4)?,
        status: r.get(5)?,
        reason: r.get(6)?,
        started: r.get(7)?,
        ended: r.get(8)?,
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
