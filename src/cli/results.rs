//! `station results`: the run history: list, show (export and history are
//! further subcommands of the same enum).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::source::open_history;
use crate::store::{RunHistory, RunRecord};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, global = true, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// All runs, newest first (on a shared store: every station's).
    List {
        /// A JSON array: id, station, operator, serial_number, stage, status, started, ...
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
    /// Export a run's result: the ICD result file, a CSV (one row per
    /// parameter) or the compensation file for the navigation computer.
    Export {
        /// A run id, or a result file.
        #[arg(required_unless_present = "serial", conflicts_with = "serial")]
        run: Option<String>,
        /// The unit's newest valid calibration (completed, stage 2, within
        /// its spec, not degraded), from any station of the store.
        #[arg(long)]
        serial: Option<String>,
        #[arg(long, value_parser = ["json", "csv", "comp"])]
        format: String,
        /// Write here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the compensation file even from a result that fails its
        /// spec or is degraded (the file's header then says so).
        #[arg(long)]
        force: bool,
        /// Judge the run by the [spec] limits of this config file instead of
        /// those of the run's own config snapshot (as `station report --spec`).
        #[arg(long, value_name = "FILE")]
        spec: Option<PathBuf>,
    },
    /// Every calibration of a unit: a table, a trend plot per parameter
    /// (SVG), and the parameters that moved by more than their combined
    /// uncertainty between calibrations.
    History {
        /// The unit's serial number.
        serial: String,
        /// The history as JSON on standard output.
        #[arg(long)]
        json: bool,
        /// The trend plot's file (default: var/reports/history-SERIAL.svg).
        #[arg(long)]
        plot: Option<PathBuf>,
    },
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    if let Command::Export { run, serial, format, out, force, spec } = &args.command {
        let spec = super::source::load_spec(spec.as_deref())?;
        let run = match (run, serial) {
            (_, Some(serial)) => newest_valid(&cfg, serial, spec.as_ref())?.to_string(),
            (Some(run), None) => run.clone(),
            (None, None) => unreachable!("clap requires a run or --serial"),
        };
        // A result file needs no store.
        return export(&cfg, spec.as_ref(), &run, format, out.as_deref(), *force);
    }
    let store = open_history(&cfg, "run `station run` first")?;
    let store = &*store;
    match args.command {
        Command::List { json } => list(store, json),
        Command::Show { run, json } => show(store, run, json),
        Command::History { serial, json, plot } => history(store, &serial, json, plot),
        Command::Export { .. } => unreachable!("handled above"),
    }
}

/// The id of `serial`'s newest run whose compensation may leave the
/// station: completed, stage 2, within its own config's spec (or `spec`,
/// from `--spec`), not degraded.
fn newest_valid(
    cfg: &crate::config::Config,
    serial: &str,
    spec: Option<&crate::report::SpecConfig>,
) -> anyhow::Result<i64> {
    crate::result::check_serial_number(serial)?;
    let store = open_history(cfg, "run `station run` first")?;
    let mut refused = Vec::new();
    // Newest first.
    for s in store.list()?.into_iter().filter(|s| s.serial_number == serial && s.stage == "gyro") {
        if s.status != "completed" {
            continue;
        }
        let rec = store.get(s.id)?;
        let Some(result) = rec.result.and_then(|v| serde_json::from_value::<crate::result::CalibrationResult>(v).ok())
        else {
            continue;
        };
        let spec = match spec {
            Some(s) => s.clone(),
            None => crate::config::Config::from_toml_str(&rec.config_toml, std::path::Path::new("(snapshot)"))
                .map(|c| c.spec)
                .unwrap_or_else(|_| cfg.spec.clone()),
        };
        let problems = crate::report::compensation_objections(&result, &spec);
        if problems.is_empty() {
            tracing::info!(run = s.id, station = %s.station, "newest valid calibration of {serial}");
            return Ok(s.id);
        }
        refused.push(format!("run {} ({}): {}", s.id, s.station, problems.join("; ")));
    }
    if refused.is_empty() {
        anyhow::bail!("no completed stage-2 calibration of '{serial}' in {}", store.describe());
    }
    anyhow::bail!(
        "no valid compensation of '{serial}' in {}: {}; export one of them by run id with --force to have it anyway",
        store.describe(),
        refused.join("; ")
    )
}

fn list(store: &dyn RunHistory, json: bool) -> anyhow::Result<ExitCode> {
    let runs = store.list()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&runs)?);
        return Ok(ExitCode::SUCCESS);
    }
    if runs.is_empty() {
        println!("no runs yet");
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:>5}  {:<12}  {:<12}  {:<24}  {:<12}  {:<5}  {:<8}  status",
        "id", "station", "operator", "started", "serial", "stage", "mode"
    );
    // A run still `running` with no live station on the store was cut off
    // (on a shared store the other stations' locks are not here to ask).
    let live = store.local_database().is_none_or(crate::store::StoreLock::is_held);
    for r in runs {
        let status = match &r.reason {
            Some(reason) => format!("{}: {reason}", r.status),
            None if r.status == "running" && !live => {
                "running? no station holds the store: cut off (marked interrupted when a station next opens it)"
                    .to_string()
            }
            None => r.status.clone(),
        };
        // What a store holds may have come from anywhere: shown, never obeyed.
        let line = format!(
            "{:>5}  {:<12}  {:<12}  {:<24}  {:<12}  {:<5}  {:<8}  {status}",
            r.id,
            r.station,
            r.operator.as_deref().unwrap_or("-"),
            r.started,
            r.serial_number,
            r.stage,
            r.mode
        );
        println!("{}", super::printable(&line));
    }
    Ok(ExitCode::SUCCESS)
}

fn show(store: &dyn RunHistory, id: i64, json: bool) -> anyhow::Result<ExitCode> {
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
    let mut text = format!("run {}: {} {} (stage {}, {} mode)\n", s.id, s.model, s.serial_number, s.stage, s.mode);
    text += &format!("  station  {}\n", s.station);
    text += &format!("  operator {}\n", s.operator.as_deref().unwrap_or("not recorded"));
    let one_line = |x: String| super::printable(&x).into_owned();
    text += &format!("  status   {}\n", one_line(rec.status().to_string()));
    text += &format!("  started  {}\n", s.started);
    text += &format!("  ended    {}\n", s.ended.as_deref().unwrap_or("-"));
    text += &format!("  config   sha256 {}\n", rec.config_digest);
    let path = |p: &Option<PathBuf>| p.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "-".into());
    text += &format!("  capture  {}\n", one_line(path(&rec.capture_path)));
    if let Some(sha) = &rec.capture_sha256 {
        text += &format!("           sha256 {sha}, {} bytes\n", rec.capture_size.unwrap_or(0));
    }
    text += &format!("  result   {}\n", one_line(path(&rec.result_path)));
    if let Some(result) = rec.result.as_ref().and_then(|v| serde_json::from_value(v.clone()).ok()) {
        text += "\n";
        match crate::verify::station::RunVerification::of_result(&result) {
            Some(v) => text += &super::verify::run_verification_text(&v),
            None => text += &super::run::result_table(&result),
        }
    }
    print!("{}", super::printable_text(&text));
}

fn export(
    cfg: &crate::config::Config,
    spec: Option<&crate::report::SpecConfig>,
    run: &str,
    format: &str,
    out: Option<&std::path::Path>,
    force: bool,
) -> anyhow::Result<ExitCode> {
    let src = super::source::resolve(run, cfg, spec)?;
    let format: crate::export::Format = format.parse()?;
    let mut text = crate::export::export(&src.result, format)?;
    if format == crate::export::Format::Comp {
        let problems = crate::report::compensation_objections(&src.result, &src.spec);
        if !problems.is_empty() {
            if !force {
                anyhow::bail!(
                    "no compensation file from this result: {}. A navigation computer loaded with it would be \
                     worse off; re-run the calibration (see `station report {run}`), or pass --force to write it \
                     anyway, marked as such",
                    problems.join("; ")
                );
            }
            let mut head = String::from("# WRITTEN WITH --force FROM A RESULT THAT SHOULD NOT BE USED:\n");
            for p in &problems {
                head.push_str(&format!("#   {p}\n"));
            }
            text = head + &text;
        }
    }
    match out {
        Some(p) => {
            std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?;
            println!("{}", p.display());
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

fn history(store: &dyn RunHistory, serial: &str, json: bool, plot: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    use crate::report::history::analyse;
    // It names the plot's file.
    crate::result::check_serial_number(serial)?;
    let entries = crate::report::history::stored_entries(store, serial)?;
    if entries.is_empty() {
        anyhow::bail!("no calibration of '{serial}' with a result in {}", store.describe());
    }
    let h = analyse(serial, &entries);
    let plot = plot.unwrap_or_else(|| PathBuf::from("var/reports").join(format!("history-{serial}.svg")));
    let svg = h.trend_svg().map_err(|e| anyhow::anyhow!("drawing the trend plot: {e}"))?;
    if let Some(dir) = plot.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(&plot, svg).with_context(|| format!("cannot write {}", plot.display()))?;
    if json {
        let mut v = serde_json::to_value(&h)?;
        v["plot"] = serde_json::Value::String(plot.display().to_string());
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", super::printable_text(&h.table()));
        println!("Trend plot: {}", plot.display());
    }
    Ok(ExitCode::SUCCESS)
}
