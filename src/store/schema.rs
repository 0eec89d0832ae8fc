//! The schema, versioned alike in both back ends (SQLite's `user_version`,
//! PostgreSQL's `station_schema` table). A leaf of the store: both back
//! ends and the migration read it, it reads neither.
//!
//! Version 1 is the single-station schema (runs). Version 2 adds the
//! station's name, the capture's size and SHA-256 and the stage-1 records
//! to both; SQLite gains the outbox (the queue for the shared store) and a
//! small key-value table, PostgreSQL the stations and the delivered outbox
//! keys. The `runs` and `stage1_records` columns are the same in both: the
//! shared SQL is written once (as macros, so that `concat!` can join it
//! into each back end's statements at compile time). Version 3 adds the
//! operator's name to `runs` (`station run --operator`), filled for older
//! runs from their result's `run.operator` ([`recorded_operator`]).

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = 3;

/// Version 1's `runs`, with the back end's id column.
macro_rules! runs_v1 {
    ($id:literal) => {
        concat!(
            "CREATE TABLE runs (
        id            ",
            $id,
            ",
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
    CREATE INDEX runs_serial ON runs (serial_number, started)"
        )
    };
}

/// Version 2's part both back ends share.
macro_rules! common_v2 {
    () => {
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
    )"
    };
}

/// Version 3, the same in both: who ran the calibration (NULL: not recorded).
macro_rules! common_v3 {
    () => {
        "ALTER TABLE runs ADD COLUMN operator TEXT"
    };
}

/// The version whose migration is followed by [`recorded_operator`]'s fill.
pub(crate) const OPERATOR_VERSION: i64 = 3;

/// The operator a run from before version 3 recorded in its result
/// (`run.operator`, written there since `--operator` exists): what the new
/// column takes for it. Anything else (no result, not JSON, no name) is None.
pub(crate) fn recorded_operator(result_json: &str) -> Option<String> {
    if !result_json.contains("\"operator\"") {
        return None;
    }
    let v: serde_json::Value = serde_json::from_str(result_json).ok()?;
    v.pointer("/run/operator")?.as_str().map(str::to_string)
}

/// Each entry migrates from version `i` to `i + 1`.
pub(crate) const SQLITE_MIGRATIONS: &[&str] = &[
    runs_v1!("INTEGER PRIMARY KEY AUTOINCREMENT"),
    concat!(
        common_v2!(),
        ";
    CREATE TABLE outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, op TEXT NOT NULL);
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
    ),
    common_v3!(),
];

/// The same versions on the server; ids come from the stations there.
pub(crate) const PG_MIGRATIONS: &[&str] = &[
    runs_v1!("BIGINT PRIMARY KEY"),
    concat!(
        common_v2!(),
        ";
    CREATE TABLE stations (no SERIAL PRIMARY KEY, name TEXT NOT NULL UNIQUE, uid TEXT NOT NULL, registered TEXT NOT NULL);
    CREATE TABLE applied_ops (station_no INTEGER NOT NULL, seq BIGINT NOT NULL, PRIMARY KEY (station_no, seq))"
    ),
    common_v3!(),
];

const _: () = assert!(SQLITE_MIGRATIONS.len() as i64 == SCHEMA_VERSION && PG_MIGRATIONS.len() as i64 == SCHEMA_VERSION);

#[cfg(test)]
mod tests {
    use super::*;

    /// The SQL as it was written out in full before the shared parts became
    /// macros: a store made by an older build migrates the same. A released
    /// version's statements never change (a store at that version would not
    /// get the new one); a new version is a new entry.
    #[test]
    fn the_statements_are_those_of_the_written_out_schema() {
        let digest = |s: &str| {
            use sha2::{Digest, Sha256};
            Sha256::digest(s.as_bytes()).iter().map(|b| format!("{b:02x}")).collect::<String>()
        };
        let sqlite: Vec<String> = SQLITE_MIGRATIONS.iter().map(|s| digest(s)).collect();
        let pg: Vec<String> = PG_MIGRATIONS.iter().map(|s| digest(s)).collect();
        // Versions 1 and 2: SHA-256 of the statements as the schema wrote
        // them out in full (git show f0faaca:src/store/migrate.rs).
        assert_eq!(
            [&sqlite[..2], &pg[..2]].concat(),
            [
                "478660ea804722d5eb4b78955cd0bf0370339032d95000fe5f5bea3cc9cbc26f",
                "ccc7fc5ca7df0ed365e34720af41840f7958e220783dce2df1caaf6122af0758",
                "5921c9663e232c8d03f2bc411e9f4bb017cd1f923433c1cd7b0f1d7db974fb2d",
                "95e247905c7171e4e85327bff9faaec5b4e8a3976c00b67d3eb86d1863c9e1dc",
            ]
        );
        // Version 3 as released with the operator column, the same in both:
        // SHA-256 of "ALTER TABLE runs ADD COLUMN operator TEXT".
        let v3 = "ef843fb6e4eb63f10acd9a6ca304cf5f73ebe9dc8f09aa2af63b9d869dc8e129";
        assert_eq!((sqlite[2].as_str(), pg[2].as_str()), (v3, v3));
        assert_eq!(digest("ALTER TABLE runs ADD COLUMN operator TEXT"), v3);
        assert!(SQLITE_MIGRATIONS[1].starts_with(common_v2!()) && PG_MIGRATIONS[1].starts_with(common_v2!()));
        assert!(SQLITE_MIGRATIONS[0].contains("AUTOINCREMENT") && PG_MIGRATIONS[0].contains("BIGINT PRIMARY KEY"));
        let op = OPERATOR_VERSION as usize - 1;
        assert_eq!((SQLITE_MIGRATIONS[op], PG_MIGRATIONS[op]), (common_v3!(), common_v3!()));
    }

    #[test]
    fn the_operator_is_taken_from_a_result_that_recorded_one() {
        let with = r#"{"schema": "station.result/1", "run": {"station": "lab-a", "operator": "A. Smith"}}"#;
        assert_eq!(recorded_operator(with).as_deref(), Some("A. Smith"));
        for without in [r#"{"run": {"station": "lab-a"}}"#, r#"{"run": {"operator": 7}}"#, "{}", "not json", ""] {
            assert_eq!(recorded_operator(without), None, "{without}");
        }
    }
}
