//! What both back ends share: the outbox entry, the error, a run's status and
//! rows, the reading and writing traits, and the clock and digest a run is
//! recorded with.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde::{Deserialize, Serialize};

use super::schema::SCHEMA_VERSION;

/// One outbox entry: a run's row as it now is, or a stage-1 record.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub(crate) enum Op {
    Run(Box<RunRow>),
    Stage1(Stage1Row),
}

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
    #[error("the shared store ({target}) has schema version {found}, newer than this station understands ({SCHEMA_VERSION}); upgrade the station (the runs made meanwhile wait in its local queue)")]
    ServerTooNew { target: String, found: i64 },
    #[error("the shared store ({target}) is unreachable: {message}; check store.url, that the server runs, and the password (store.password_file / store.password_env)")]
    Unreachable { target: String, message: String },
    #[error("the shared store ({target}): {message}")]
    Server { target: String, message: String },
    #[error("store config: {0}")]
    Config(String),
    #[error("station name '{name}' is already used in the shared store by another station (registered {since}); give this one its own [station] name")]
    NameTaken { name: String, since: String },
    #[error("this station has never reached the shared store ({target}), so it has no station number for its run ids yet ({message}); start it once with the server reachable")]
    NeverRegistered { target: String, message: String },
}

/// Where a run ended up.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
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
    /// Who runs it (`station run --operator`, `ctl start --operator`).
    pub operator: Option<String>,
}

/// One row of `station results list`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub id: i64,
    /// The station that made the run (`[station] name`).
    pub station: String,
    /// Who ran it, when named (`--operator`); null for a run without one.
    pub operator: Option<String>,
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
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    #[serde(flatten)]
    pub summary: RunSummary,
    pub config_digest: String,
    pub config_toml: String,
    pub capture_path: Option<PathBuf>,
    /// Bytes of the raw capture at the end of the run.
    pub capture_size: Option<i64>,
    /// SHA-256 of the raw capture (hex) at the end of the run.
    pub capture_sha256: Option<String>,
    pub result_path: Option<PathBuf>,
    /// The ICD result file, when the run produced one.
    pub result: Option<serde_json::Value>,
}

impl RunRecord {
    pub fn status(&self) -> RunStatus {
        RunStatus::from_db(&self.summary.status, self.summary.reason.clone())
    }
}

/// A run row exactly as stored (the result as its text): what the outbox
/// carries and `store migrate` copies, so that no field changes on the way.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    pub id: i64,
    pub station: String,
    /// Absent from an outbox entry queued by a build before schema 3.
    #[serde(default)]
    pub operator: Option<String>,
    pub model: String,
    pub serial_number: String,
    pub stage: String,
    pub mode: String,
    pub started: String,
    pub ended: Option<String>,
    pub status: String,
    pub reason: Option<String>,
    pub config_toml: String,
    pub config_digest: String,
    pub capture_path: Option<String>,
    pub capture_size: Option<i64>,
    pub capture_sha256: Option<String>,
    pub result_path: Option<String>,
    pub result_json: Option<String>,
}

impl RunRow {
    pub fn summary(&self) -> RunSummary {
        RunSummary {
            id: self.id,
            station: self.station.clone(),
            operator: self.operator.clone(),
            model: self.model.clone(),
            serial_number: self.serial_number.clone(),
            stage: self.stage.clone(),
            mode: self.mode.clone(),
            status: self.status.clone(),
            reason: self.reason.clone(),
            started: self.started.clone(),
            ended: self.ended.clone(),
        }
    }

    pub fn record(&self) -> RunRecord {
        RunRecord {
            summary: self.summary(),
            config_digest: self.config_digest.clone(),
            config_toml: self.config_toml.clone(),
            capture_path: self.capture_path.as_ref().map(PathBuf::from),
            capture_size: self.capture_size,
            capture_sha256: self.capture_sha256.clone(),
            result_path: self.result_path.as_ref().map(PathBuf::from),
            result: self.result_json.as_deref().and_then(|s| serde_json::from_str(s).ok()),
        }
    }
}

/// One stage-1 record as the store keeps it: the whole stage-1 result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage1Row {
    pub serial_number: String,
    /// `<date compact>-<digest>` (`stage1::store`).
    pub id: String,
    /// RFC 3339 UTC.
    pub date: String,
    /// The station that measured it.
    pub station: String,
    pub result_json: String,
}

/// What `status` and `station store check` say about the store.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StoreHealth {
    /// "sqlite" or "postgres".
    pub kind: String,
    /// Records waiting in the local queue for the shared store.
    pub queued: u64,
    /// Why the last delivery failed, while the shared store is away.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server_error: Option<String>,
}

/// Reading the history: every station's runs (a shared store) or this
/// station's (SQLite).
pub trait RunHistory: Send {
    /// For messages: the database file or the server.
    fn describe(&self) -> String;
    /// All runs, newest first.
    fn list(&self) -> Result<Vec<RunSummary>, StoreError>;
    fn get(&self, id: i64) -> Result<RunRecord, StoreError>;
    /// A unit's stage-1 records, oldest first (by date, then id).
    fn stage1_records(&self, serial: &str) -> Result<Vec<Stage1Row>, StoreError>;
    /// The SQLite file whose instance lock says whether a station is live
    /// on it (none for a shared store).
    fn local_database(&self) -> Option<&Path> {
        None
    }
}

/// What a station writes.
pub trait RunStore: RunHistory {
    /// The station's name, recorded with every run.
    fn station(&self) -> &str;
    /// Runs left `running` by a crash or power loss become `interrupted`.
    fn mark_interrupted(&self) -> Result<Vec<i64>, StoreError>;
    fn begin(&self, run: &NewRun) -> Result<i64, StoreError>;
    /// Set the capture path once it is known.
    fn set_capture(&self, id: i64, capture: &Path) -> Result<(), StoreError>;
    /// The capture's size and SHA-256 once it is closed.
    fn set_capture_digest(&self, id: i64, size: u64, sha256: &str) -> Result<(), StoreError>;
    /// End a run: its status, and the result when there is one.
    fn finish(
        &self,
        id: i64,
        status: &RunStatus,
        result_json: Option<&str>,
        result_path: Option<&Path>,
    ) -> Result<(), StoreError>;
    fn save_stage1(&self, rec: &Stage1Row) -> Result<(), StoreError>;
    fn health(&self) -> StoreHealth;
    /// Deliver what waits for the shared store now (the delivery thread
    /// does it by itself); returns the records new to the server.
    fn flush(&self) -> Result<usize, StoreError> {
        Ok(0)
    }
}

/// Now, RFC 3339 UTC with milliseconds.
pub fn now_rfc3339() -> String {
    humantime::format_rfc3339_millis(SystemTime::now()).to_string()
}

/// SHA-256 (hex) and size of a file, read in pieces.
pub fn file_digest(path: &Path) -> std::io::Result<(u64, String)> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((n, h.finalize().iter().map(|b| format!("{b:02x}")).collect()))
}
