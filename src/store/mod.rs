//! The run history behind one interface, [`RunStore`] (writes) over
//! [`RunHistory`] (reads), with two back ends chosen by `store.kind`:
//!
//! - `sqlite` (default): the station's own embedded database
//!   (`store.database`, WAL mode), [`Store`]; one station, nothing to install.
//! - `postgres`: a PostgreSQL server many stations share ([`FleetStore`]).
//!   Every write goes first into the station's own SQLite database, in the
//!   same transaction as an entry of its outbox, and a delivery thread
//!   takes the outbox to the server in order, each entry exactly once
//!   (keyed by station number and outbox sequence). With the server away
//!   the station keeps calibrating; the queue waits, survives a restart,
//!   and is delivered when the server is back. Reads come from the server:
//!   every station's runs and stage-1 records.
//!
//! One row per run: station, operator (when named), unit, stage, mode, start and end (RFC 3339,
//! UTC), status (running, completed, failed with a reason, aborted,
//! interrupted), the config snapshot and digest, the raw capture's path,
//! size and SHA-256 (the capture stays on the station's disk), the result
//! JSON. A run still `running` when the store is opened by a station was
//! cut off by a crash or power loss: [`RunStore::mark_interrupted`] marks it.
//! Both back ends have the same versioned schema (`migrate`), refused when
//! the database is newer than the binary.

mod lock;
mod migrate;
mod open;
mod postgres;
mod queue;
mod schema;
mod sqlite;
mod types;

pub use lock::{lock_path, LockError, StoreLock};
pub use migrate::{migrate_history, MigrateReport};
pub use open::{open_history, open_station};
pub use postgres::PgStore;
pub(crate) use queue::register;
pub use queue::FleetStore;
pub use schema::SCHEMA_VERSION;
pub use sqlite::{Store, RUN_ID_BLOCK};
pub use types::{
    file_digest, now_rfc3339, NewRun, RunHistory, RunRecord, RunRow, RunStatus, RunStore, RunSummary, Stage1Row,
    StoreError, StoreHealth,
};
