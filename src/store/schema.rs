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
//! into each back end's statements at compile time).

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = 2;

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

/// Each entry migrates from version `i` to `i + 1`.
pub(crate) const SQLITE_MIGRATIONS: &[&str] = &[
    runs_v1!("INTEGER PRIMARY KEY AUTOINCREMENT"),
    concat!(
        common_v2!(),
        ";
    CREATE TABLE outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, op TEXT NOT NULL);
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
    ),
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
];

const _: () = assert!(SQLITE_MIGRATIONS.len() as i64 == SCHEMA_VERSION && PG_MIGRATIONS.len() as i64 == SCHEMA_VERSION);

#[cfg(test)]
mod tests {
    use super::*;

    /// The SQL as it was written out in full before the shared parts became
    /// macros: a store made by an older build migrates the same.
    #[test]
    fn the_statements_are_those_of_the_written_out_schema() {
        let digest = |s: &str| {
            use sha2::{Digest, Sha256};
            Sha256::digest(s.as_bytes()).iter().map(|b| format!("{b:02x}")).collect::<String>()
        };
        let all: Vec<String> = SQLITE_MIGRATIONS.iter().chain(PG_MIGRATIONS).map(|s| digest(s)).collect();
        // SHA-256 of the four statements as the schema wrote them out in full
        // (git show f0faaca:src/store/migrate.rs).
        assert_eq!(
            all,
            [
                "478660ea804722d5eb4b78955cd0bf0370339032d95000fe5f5bea3cc9cbc26f",
                "ccc7fc5ca7df0ed365e34720af41840f7958e220783dce2df1caaf6122af0758",
                "5921c9663e232c8d03f2bc411e9f4bb017cd1f923433c1cd7b0f1d7db974fb2d",
                "95e247905c7171e4e85327bff9faaec5b4e8a3976c00b67d3eb86d1863c9e1dc",
            ]
        );
        assert!(SQLITE_MIGRATIONS[1].starts_with(common_v2!()) && PG_MIGRATIONS[1].starts_with(common_v2!()));
        assert!(SQLITE_MIGRATIONS[0].contains("AUTOINCREMENT") && PG_MIGRATIONS[0].contains("BIGINT PRIMARY KEY"));
    }
}
