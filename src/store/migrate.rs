//! The schema, versioned alike in both back ends (SQLite's `user_version`,
//! PostgreSQL's `station_schema` table), and `station store migrate`: a
//! station's SQLite history copied into the shared store.
//!
//! Version 1 is the single-station schema (runs). Version 2 adds the
//! station's name, the capture's size and SHA-256 and the stage-1 records
//! to both; SQLite gains the outbox (the queue for the shared store) and a
//! small key-value table, PostgreSQL the stations and the delivered outbox
//! keys. The `runs` and `stage1_records` columns are the same in both.

use super::postgres::PgStore;
use super::sqlite::{Store, RUN_ID_BLOCK};
use super::{RunRow, Stage1Row, StoreError};

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = 2;

const RUNS_V1: &str = "CREATE TABLE runs (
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
    CREATE INDEX runs_serial ON runs (serial_number, started)";

#[cfg(test)]
const COMMON_V2: &str = "ALTER TABLE runs ADD COLUMN station TEXT NOT NULL DEFAULT '';
    ALTER TABLE runs ADD COLUMN capture_size BIGINT;
    ALTER TABLE runs ADD COLUMN capture_sha256 TEXT;
    CREATE TABLE stage1_records (
        serial_number TEXT NOT NULL,
        id            TEXT NOT NULL,
        date          TEXT NOT NULL,
        station       TEXT NOT NULL,
        result_json   TEXT NOT NULL,
        PRIMARY KEY (serial_number, id)
    )";

/// Each entry migrates from version `i` to `i + 1`.
pub(crate) const SQLITE_MIGRATIONS: &[&str] = &[
    RUNS_V1,
    // COMMON_V2 and the queue.
    "ALTER TABLE runs ADD COLUMN station TEXT NOT NULL DEFAULT '';
    ALTER TABLE runs ADD COLUMN capture_size BIGINT;
    ALTER TABLE runs ADD COLUMN capture_sha256 TEXT;
    CREATE TABLE stage1_records (
        serial_number TEXT NOT NULL,
        id            TEXT NOT NULL,
        date          TEXT NOT NULL,
        station       TEXT NOT NULL,
        result_json   TEXT NOT NULL,
        PRIMARY KEY (serial_number, id)
    );
    CREATE TABLE outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, op TEXT NOT NULL);
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
];

/// The same versions on the server; ids come from the stations there.
pub(crate) const PG_MIGRATIONS: &[&str] = &[
    "CREATE TABLE runs (
        id            BIGINT PRIMARY KEY,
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
    CREATE INDEX runs_serial ON runs (serial_number, started)",
    "ALTER TABLE runs ADD COLUMN station TEXT NOT NULL DEFAULT '';
    ALTER TABLE runs ADD COLUMN capture_size BIGINT;
    ALTER TABLE runs ADD COLUMN capture_sha256 TEXT;
    CREATE TABLE stage1_records (
        serial_number TEXT NOT NULL,
        id            TEXT NOT NULL,
        date          TEXT NOT NULL,
        station       TEXT NOT NULL,
        result_json   TEXT NOT NULL,
        PRIMARY KEY (serial_number, id)
    );
    CREATE TABLE stations (no SERIAL PRIMARY KEY, name TEXT NOT NULL UNIQUE, uid TEXT NOT NULL, registered TEXT NOT NULL);
    CREATE TABLE applied_ops (station_no INTEGER NOT NULL, seq BIGINT NOT NULL, PRIMARY KEY (station_no, seq))",
];

const _: () = assert!(SQLITE_MIGRATIONS.len() as i64 == SCHEMA_VERSION && PG_MIGRATIONS.len() as i64 == SCHEMA_VERSION);

#[cfg(test)]
#[test]
fn both_back_ends_add_the_same_columns() {
    // The shared part of version 2 is written out in each list; keep them equal.
    assert!(SQLITE_MIGRATIONS[1].starts_with(COMMON_V2));
    assert!(PG_MIGRATIONS[1].starts_with(COMMON_V2));
    assert!(SQLITE_MIGRATIONS[0].contains("CREATE INDEX runs_serial"));
}

/// What `station store migrate` did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MigrateReport {
    pub station: String,
    pub station_no: i64,
    /// Runs copied now.
    pub runs_copied: usize,
    /// Runs the shared store had already (an earlier migrate, or delivered).
    pub runs_present: usize,
    pub stage1_copied: usize,
    pub stage1_present: usize,
}

/// The id a run of station number `station_no` gets in the shared store:
/// a run from before the station joined (id below [`RUN_ID_BLOCK`]) moves
/// into the station's block, a run made on the shared store keeps its id.
pub fn fleet_id(station_no: i64, local_id: i64) -> i64 {
    if local_id < RUN_ID_BLOCK {
        station_no * RUN_ID_BLOCK + local_id
    } else {
        local_id
    }
}

/// Copy every run and stage-1 record of `local` (plus `stage1_files`, the
/// records kept as files) into `pg` as station `station_no`. Nothing is
/// changed on the station; running it again copies nothing twice.
pub fn migrate_history(
    local: &Store,
    pg: &PgStore,
    station: &str,
    station_no: i64,
    stage1_files: Vec<Stage1Row>,
) -> Result<MigrateReport, StoreError> {
    let mut report = MigrateReport { station: station.to_string(), station_no, ..Default::default() };
    let rows: Vec<RunRow> = local
        .rows()?
        .into_iter()
        .map(|mut r| {
            r.id = fleet_id(station_no, r.id);
            if r.station.is_empty() {
                r.station = station.to_string();
            }
            r
        })
        .collect();
    for chunk in rows.chunks(200) {
        let copied = pg.insert_runs_if_absent(chunk.to_vec())?;
        report.runs_copied += copied;
        report.runs_present += chunk.len() - copied;
    }
    let mut stage1 = Vec::new();
    let mut serials: Vec<String> = stage1_files.iter().map(|r| r.serial_number.clone()).collect();
    serials.extend(local.stage1_serials()?);
    serials.sort();
    serials.dedup();
    for s in &serials {
        stage1.extend(local.stage1_records(s)?);
    }
    stage1.extend(stage1_files);
    stage1.sort_by(|a, b| (&a.serial_number, &a.id).cmp(&(&b.serial_number, &b.id)));
    stage1.dedup_by(|a, b| a.serial_number == b.serial_number && a.id == b.id);
    let copied = pg.insert_stage1_if_absent(stage1.clone())?;
    report.stage1_copied = copied;
    report.stage1_present = stage1.len() - copied;
    Ok(report)
}
