//! The schema-2 statements as a schema-2 build wrote them (copied from
//! `git show f0faaca:src/store/migrate.rs`; their SHA-256 is checked
//! against the digests `src/store/schema.rs` pins): a store made by the old
//! build, for the tests that open one with this build.

#![allow(dead_code)]

use sha2::{Digest, Sha256};

/// SQLite, versions 1 and 2.
pub const SQLITE: [&str; 2] = [
    "CREATE TABLE runs (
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
    CREATE TABLE outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, op TEXT NOT NULL);
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
];

/// PostgreSQL, versions 1 and 2.
pub const PG: [&str; 2] = [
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

/// The digests `src/store/schema.rs` pins for versions 1 and 2.
pub const DIGESTS: [&str; 4] = [
    "478660ea804722d5eb4b78955cd0bf0370339032d95000fe5f5bea3cc9cbc26f",
    "ccc7fc5ca7df0ed365e34720af41840f7958e220783dce2df1caaf6122af0758",
    "5921c9663e232c8d03f2bc411e9f4bb017cd1f923433c1cd7b0f1d7db974fb2d",
    "95e247905c7171e4e85327bff9faaec5b4e8a3976c00b67d3eb86d1863c9e1dc",
];

/// These are the old statements, byte for byte.
pub fn assert_verbatim() {
    let digest = |s: &str| Sha256::digest(s.as_bytes()).iter().map(|b| format!("{b:02x}")).collect::<String>();
    let got: Vec<String> = SQLITE.iter().chain(&PG).map(|s| digest(s)).collect();
    assert_eq!(got, DIGESTS);
}
