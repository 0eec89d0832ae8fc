//! `station store check|migrate`: the store's state, and a station's SQLite
//! history copied into the shared store.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::config::{Config, StoreKind};
use crate::store::{PgStore, Stage1Row, Store, SCHEMA_VERSION};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, global = true, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Connectivity, schema versions and the local queue's length; exit 1
    /// when the shared store cannot be reached or its schema is newer.
    Check {
        /// One JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Copy this station's SQLite history (runs with every field, and its
    /// stage-1 records) into the shared store (`kind = "postgres"`). The
    /// station's files are left as they are; running it again copies nothing twice.
    Migrate {
        /// The SQLite database to copy (default: store.database).
        #[arg(long)]
        from: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    match args.command {
        Command::Check { json } => check(&cfg, json),
        Command::Migrate { from, json } => migrate(&cfg, from, json),
    }
}

#[derive(serde::Serialize)]
struct CheckReport {
    kind: &'static str,
    station: String,
    database: String,
    local_schema: Option<i64>,
    binary_schema: i64,
    queued: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    server: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    server_schema: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    server_error: Option<String>,
}

fn check(cfg: &Config, json: bool) -> anyhow::Result<ExitCode> {
    let db = &cfg.store.database;
    let mut rep = CheckReport {
        kind: match cfg.store.kind {
            StoreKind::Sqlite => "sqlite",
            StoreKind::Postgres => "postgres",
        },
        station: cfg.station.resolved_name(),
        database: db.display().to_string(),
        local_schema: None,
        binary_schema: SCHEMA_VERSION,
        queued: 0,
        server: None,
        server_schema: None,
        server_error: None,
    };
    let mut ok = true;
    if db.exists() {
        let conn = rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .with_context(|| format!("cannot open {}", db.display()))?;
        let v: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .with_context(|| format!("{} is not a station database", db.display()))?;
        rep.local_schema = Some(v);
        if v > SCHEMA_VERSION {
            ok = false;
        }
        if v >= 2 {
            rep.queued = conn.query_row("SELECT COUNT(*) FROM outbox", [], |r| r.get::<_, i64>(0)).unwrap_or(0) as u64;
        }
    }
    if cfg.store.kind == StoreKind::Postgres {
        let pg = PgStore::from_config(&cfg.store)?;
        rep.server = Some(pg.target().to_string());
        match pg.schema_version() {
            Ok(v) => {
                rep.server_schema = Some(v);
                if v > SCHEMA_VERSION {
                    ok = false;
                    rep.server_error = Some(format!(
                        "the server's schema {v} is newer than this station's {SCHEMA_VERSION}: upgrade the station"
                    ));
                }
            }
            Err(e) => {
                ok = false;
                rep.server_error = Some(e.to_string());
            }
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!("store      {} ({})", rep.kind, rep.database);
        println!("station    {}", super::printable(&rep.station));
        let local = rep.local_schema.map_or("none yet".to_string(), |v| v.to_string());
        println!("schema     local {local}, this station {SCHEMA_VERSION}");
        if let Some(s) = &rep.server {
            let v = rep.server_schema.map_or("-".to_string(), |v| v.to_string());
            println!("server     {s}: schema {v}");
            println!("queue      {} record(s) waiting for the server", rep.queued);
        }
        if let Some(e) = &rep.server_error {
            println!("problem    {}", super::printable(e));
        }
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(super::exit::ERROR) })
}

fn migrate(cfg: &Config, from: Option<PathBuf>, json: bool) -> anyhow::Result<ExitCode> {
    if cfg.store.kind != StoreKind::Postgres {
        anyhow::bail!(
            "store migrate copies into the shared store: set [store] kind = \"postgres\" and url in the config first"
        );
    }
    let db = from.unwrap_or_else(|| cfg.store.database.clone());
    if !db.exists() {
        anyhow::bail!("no SQLite history at {} to migrate (store.database or --from)", db.display());
    }
    let name = cfg.station.resolved_name();
    let local = Store::open_for_station(&db, &name)?;
    let pg = PgStore::from_config(&cfg.store)?;
    let station_no = crate::store::register(&local, &pg, &name)?;
    let files = stage1_files(cfg, &name)?;
    let rep = crate::store::migrate_history(&local, &pg, &name, station_no, files)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!(
            "station {} (number {station_no}): {} run(s) copied, {} already there; {} stage-1 record(s) copied, {} already there",
            super::printable(&name),
            rep.runs_copied,
            rep.runs_present,
            rep.stage1_copied,
            rep.stage1_present
        );
        println!(
            "run N of this station's history is run {} + N in the shared store",
            station_no * crate::store::RUN_ID_BLOCK
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The stage-1 records kept as files under `store.results_dir/stage1/`.
fn stage1_files(cfg: &Config, station: &str) -> anyhow::Result<Vec<Stage1Row>> {
    let dir = cfg.store.results_dir.join("stage1");
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", dir.display())),
    };
    let mut rows = Vec::new();
    for e in entries {
        let e = e.with_context(|| format!("reading {}", dir.display()))?;
        let Some(serial) = e.file_name().to_str().map(str::to_string) else { continue };
        if crate::result::check_serial_number(&serial).is_err() || !e.path().is_dir() {
            continue;
        }
        for rec in crate::stage1::store::list(&cfg.store.results_dir, &serial)? {
            rows.push(crate::stage1::store::to_row(&rec, station));
        }
    }
    Ok(rows)
}
