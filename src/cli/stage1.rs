//! The command-line side of stage 1 (`station run --stage accel`,
//! `station replay --stage accel`) and of stage 2's use of the stored
//! stage-1 parameters: files, the run database, the clock, anyhow. The
//! stage-1 computation itself is `crate::stage1` (pure, synchronous).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use crate::config::Config;
use crate::control::{Hub, Stage};
use crate::daemon::{JobSpec, Station};
use crate::result::{AccelStage1Result, CalibrationResult, Misalignment, UnitIdent};
use crate::stage1::store::{self, Stage1Record};
use crate::stage1::{PositionReport, Stage1Outcome};

/// A stage-1 run's products.
#[derive(Debug)]
pub struct AccelRun {
    pub run_id: i64,
    pub capture: PathBuf,
    pub result: CalibrationResult,
    pub result_path: PathBuf,
    pub record: Stage1Record,
}

/// Stage 1 over a recording whose sidecar carries the table-reported
/// positions (`stage1_positions`): what `station replay --stage accel` does.
pub fn replay_accel(cfg: &Config, capture: &Path) -> anyhow::Result<(Stage1Outcome, CalibrationResult)> {
    Ok(crate::replay::stage1(cfg, &crate::replay::Capture::open(capture, false)?, &|| {})?)
}

/// `station run --stage accel` as a library call (no terminal, no
/// prompts answered but by the simulator's auto-confirm): the live stage-1
/// run through the station ([`Station::run_job`]), the same code path as
/// `station run --stage accel` and `station ctl start --stage accel`.
/// Each position is commanded on the table, confirmed in position, read
/// back and dwelt at; a bad one is re-measured. The recording's sidecar
/// carries the table-reported positions, and stage 1 over that recording
/// (what `station replay --stage accel` does) gives the stored numbers.
pub fn run_accel(cfg: &Config, serial: &str, quiet: bool) -> anyhow::Result<AccelRun> {
    store::unit_dir(&cfg.store.results_dir, serial)?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let rr = rt.block_on(async {
        let (hub, _commands) = Hub::new();
        let station = Station::open(cfg.clone(), hub)?;
        let spec = JobSpec {
            stage: Stage::Accel,
            mode: None,
            unit: UnitIdent { model: cfg.imu.model.clone(), serial_number: serial.to_string() },
            operator: None,
        };
        anyhow::Ok(station.run_job(spec, CancellationToken::new(), CancellationToken::new()).await)
    })?;
    let capture = PathBuf::from(rr.capture_path.clone().unwrap_or_default());
    if rr.status != "completed" {
        anyhow::bail!(
            "stage 1 (run {}) {}: {}{}",
            rr.run,
            rr.status,
            rr.reason.as_deref().unwrap_or("-"),
            rr.capture_path.as_deref().map(|p| format!(" (the raw capture {p} is kept)")).unwrap_or_default()
        );
    }
    let result = std::sync::Arc::unwrap_or_clone(rr.result.context("the completed stage-1 run returned no result")?);
    let record = stored_record(cfg, &result)?;
    if !quiet {
        print!("{}", result_text(&result));
    }
    Ok(AccelRun {
        run_id: rr.run,
        capture,
        result_path: PathBuf::from(rr.result_path.unwrap_or_default()),
        result,
        record,
    })
}

/// The stage-1 record a run's result was stored as (`run.stage1_record`).
pub fn stored_record(cfg: &Config, result: &CalibrationResult) -> anyhow::Result<Stage1Record> {
    let id = result
        .run
        .get("stage1_record")
        .and_then(|r| r["id"].as_str())
        .context("the result names no stored stage-1 record")?;
    let path = store::unit_dir(&cfg.store.results_dir, &result.imu.serial_number)?.join(format!("{id}.json"));
    Ok(store::load(&path)?)
}

/// The parameters with 1-sigma and the per-position residuals.
pub fn outcome_text(o: &Stage1Outcome) -> String {
    text(&o.result, o.used, o.gravity_m_s2, o.table_sigma_arcsec, &o.positions)
}

/// The same text from a stage-1 result file (its `run` map has the positions).
pub fn result_text(r: &CalibrationResult) -> String {
    #[derive(serde::Deserialize)]
    struct Pos {
        label: String,
        residual_m_s2: [f64; 3],
        standardized_residual: f64,
        used: bool,
        #[serde(default)]
        reason: Option<String>,
    }
    let Some(a) = &r.accel_stage1 else { return String::new() };
    let f = |k: &str| r.run.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
    let positions: Vec<PositionReport> = r
        .run
        .get("positions")
        .and_then(|v| serde_json::from_value::<Vec<Pos>>(v.clone()).ok())
        .unwrap_or_default()
        .into_iter()
        .map(|p| PositionReport {
            label: p.label,
            residual_m_s2: p.residual_m_s2,
            standardized_residual: p.standardized_residual,
            used: p.used,
            reason: p.reason,
        })
        .collect();
    let used = r.run.get("positions_used").and_then(|v| v.as_u64()).unwrap_or(0) as usize;
    text(a, used, f("gravity_m_s2"), f("table_sigma_arcsec"), &positions)
}

#[allow(clippy::needless_range_loop)] // k indexes several parallel arrays
fn text(r: &AccelStage1Result, used: usize, g: f64, table_sigma_arcsec: f64, positions: &[PositionReport]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "stage 1: {used} positions used, g = {g:.6} m/s^2, table attitude error seen {table_sigma_arcsec:.2} arcsec"
    );
    let _ = writeln!(s, "{:<22} {:>14} {:>12}  unit", "parameter", "estimate", "1-sigma");
    let ax = ["x", "y", "z"];
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3e} {:>12.2e}  m/s^2",
            format!("accel bias {}", ax[k]),
            r.bias_m_s2[k],
            r.bias_sigma_m_s2[k]
        );
    }
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3} {:>12.3}  ppm",
            format!("accel sf {}", ax[k]),
            r.scale_factor_ppm[k],
            r.scale_factor_sigma_ppm[k]
        );
    }
    let (m, ms) = (r.misalignment_arcsec.to_array(), r.misalignment_sigma_arcsec.to_array());
    for k in 0..6 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3} {:>12.3}  arcsec",
            format!("accel mis {}", Misalignment::KEYS[k]),
            m[k],
            ms[k]
        );
    }
    let _ =
        writeln!(s, "{:<6} {:>11} {:>11} {:>11} {:>7}  residual (ug), |standardized|", "pos", "x", "y", "z", "z-max");
    let ug = 1e6 / 9.80665;
    for p in positions {
        let res = p.residual_m_s2;
        let _ = writeln!(
            s,
            "{:<6} {:>11.2} {:>11.2} {:>11.2} {:>7.2}{}",
            p.label,
            res[0] * ug,
            res[1] * ug,
            res[2] * ug,
            p.standardized_residual,
            if p.used {
                String::new()
            } else {
                format!("  not used ({}); re-measured", p.reason.as_deref().unwrap_or("bad"))
            }
        );
    }
    s
}

/// For stage 2 (`station run`, `station replay`): the stage-1 record to
/// apply to `serial`, the newest stored one. An unreadable store is an error
/// (never silently none).
pub fn stage1_for(cfg: &Config, serial: &str) -> anyhow::Result<Option<Stage1Record>> {
    store::for_stage2(cfg, serial).map_err(Into::into)
}

/// The line stage 2 prints about it.
pub fn applied_line(r: Option<&Stage1Record>) -> String {
    match r {
        Some(r) => format!("stage-1 compensation applied: {}", r.describe()),
        None => "stage-1 compensation: none stored for this unit (run `station run --stage accel` first)".into(),
    }
}

/// Which stage a `station run` or `station replay` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum StageArg {
    /// Stage 2: gyros (and the accelerometer turn-on bias), absorbers fitted.
    #[default]
    Gyro,
    /// Stage 1: accelerometers on the precise table, rigid mount, gyros off.
    Accel,
}

/// `station replay --stage accel CAPTURE --config C --out R`.
pub fn replay_cmd(cfg: &Config, capture: &Path, out: &Path, quiet: bool) -> anyhow::Result<std::process::ExitCode> {
    let (outcome, result) = replay_accel(cfg, capture)?;
    std::fs::write(out, result.to_json_pretty()).with_context(|| format!("writing {}", out.display()))?;
    if !quiet {
        print!("{}", outcome_text(&outcome));
        println!("result written to {}", out.display());
        println!("(not stored for stage 2: `station run --stage accel` stores what it measures)");
    }
    let failures = crate::report::spec_failures(&result, &cfg.spec);
    Ok(std::process::ExitCode::from(crate::cli::exit::of_spec(&failures)))
}

/// The same line from a stage-2 result's `run.stage1_applied`.
pub fn applied_line_of(r: &CalibrationResult) -> String {
    match r.run.get("stage1_applied") {
        Some(a @ serde_json::Value::Object(_)) => format!(
            "stage-1 compensation applied: stage-1 record {} of {} ({})",
            a["id"].as_str().unwrap_or("?"),
            a["date"].as_str().unwrap_or("?"),
            a["path"].as_str().unwrap_or("?")
        ),
        _ => applied_line(None),
    }
}
