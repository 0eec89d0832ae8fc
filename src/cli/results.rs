//! `station results`: the run history: list, show (export and history are
//! further subcommands of the same enum).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::store::{RunRecord, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The config file whose `store.database` is read (default: ./station.toml).
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// All runs, newest first.
    List {
        /// A JSON array: id, serial_number, stage, status, started, ...
        #[arg(long)]
        json: bool,
    },
    /// One run: its record and result.
    Show {
        /// The run id (from `station results list`).
        run: i64,
        /// The whole record as JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::run::load_config(args.config.as_deref())?;
    let store = Store::open_existing(&cfg.store.database).with_context(|| {
        format!("no run history at {} (store.database) yet: run `station run` first", cfg.store.database.display())
    })?;
    match args.command {
        Command::List { json } => list(&store, json),
        Command::Show { run, json } => show(&store, run, json),
    }
}

fn list(store: &Store, json: bool) -> anyhow::Result<ExitCode> {
    let runs = store.list()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&runs)?);
        return Ok(ExitCode::SUCCESS);
    }
    if runs.is_empty() {
        println!("no runs yet");
        return Ok(ExitCode::SUCCESS);
    }
    println!("{:>5}  {:<24}  {:<12}  {:<5}  {:<8}  status", "id", "started", "serial", "stage", "mode");
    for r in runs {
        let status = match &r.reason {
            Some(reason) => format!("{}: {reason}", r.status),
            None => r.status.clone(),
        };
        println!("{:>5}  {:<24}  {:<12}  {:<5}  {:<8}  {status}", r.id, r.started, r.serial_number, r.stage, r.mode);
    }
    Ok(ExitCode::SUCCESS)
}

fn show(store: &Store, id: i64, json: bool) -> anyhow::Result<ExitCode> {
    let rec = store.get(id)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rec)?);
        return Ok(ExitCode::SUCCESS);
    }
    print_record(&rec);
    Ok(ExitCode::SUCCESS)
}

fn print_record(rec: &RunRecord) {
    let s = &rec.summary;
    println!("run {}: {} {} (stage {}, {} mode)", s.id, s.model, s.serial_number, s.stage, s.mode);
    println!("  status   {}", rec.status());
    println!("  started  {}", s.started);
    println!("  ended    {}", s.ended.as_deref().unwrap_or("-"));
    println!("  config   sha256 {}", rec.config_digest);
    let path = |p: &Option<PathBuf>| p.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "-".into());
    println!("  capture  {}", path(&rec.capture_path));
    println!("  result   {}", path(&rec.result_path));
    if let Some(result) = rec.result.as_ref().and_then(|v| serde_json::from_value(v.clone()).ok()) {
        println!();
        print!("{}", super::run::result_table(&result));
    }
}
