//! Opening the store `store.kind` names: for a station to write, or for its
//! history to be read.

use super::postgres::PgStore;
use super::queue::FleetStore;
use super::sqlite::Store;
use super::types::{RunHistory, RunStore, StoreError};
use crate::config::{Config, StoreKind};

/// The store a station writes to (`station run`, `station daemon`), with
/// its runs left `running` not yet marked (the caller holds the lock).
pub fn open_station(cfg: &Config) -> Result<Box<dyn RunStore>, StoreError> {
    let name = cfg.station.resolved_name();
    match cfg.store.kind {
        StoreKind::Sqlite => Ok(Box::new(Store::open_for_station(&cfg.store.database, &name)?)),
        StoreKind::Postgres => Ok(Box::new(FleetStore::open(cfg, &name)?)),
    }
}

/// The history to read (`station results`, `station report`): the shared
/// store, or the station's SQLite file, which must exist.
pub fn open_history(cfg: &Config) -> Result<Box<dyn RunHistory>, StoreError> {
    match cfg.store.kind {
        StoreKind::Sqlite => Ok(Box::new(Store::open_existing(&cfg.store.database)?)),
        StoreKind::Postgres => {
            let pg = PgStore::from_config(&cfg.store)?;
            pg.check_version()?;
            Ok(Box::new(pg))
        }
    }
}
