//! `station replay`: run the engine over a capture and write the result.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::config::Config;
use crate::engine::{observability_of, Event};
use crate::result::CalibrationResult;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture: raw serial bytes (docs/icd.md section 1), or a candump log with --can.
    pub capture: PathBuf,
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Where to write the result (docs/icd.md section 5 JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// The capture is a candump log (docs/icd.md section 2).
    #[arg(long)]
    pub can: bool,
    /// Passes over the capture (default: filter.passes, 2): pass n+1 applies
    /// pass n's estimates as compensation.
    #[arg(long)]
    pub passes: Option<u32>,
    /// `accel`: stage 1 over a multi-position recording (its sidecar carries
    /// the table-reported positions). `gyro` (default): stage 2, applying the
    /// newest stored stage-1 record of the unit.
    #[arg(long, value_enum, default_value = "gyro")]
    pub stage: crate::cli::stage1::StageArg,
    /// Stage 2's stage-1 compensation: `latest` (the unit's newest stored
    /// record under store.results_dir), `none`, or a record FILE.
    #[arg(long, value_name = "latest|none|FILE", default_value = "latest")]
    pub stage1: String,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // The station's config, found as for every command, its relative paths
    // resolved as `station run` has them (store.results_dir for --stage1).
    let cfg = super::locate::load_config(args.config.as_deref())?;
    if args.stage == crate::cli::stage1::StageArg::Accel {
        return crate::cli::stage1::replay_cmd(&cfg, &args.capture, &args.out, crate::cli::quiet());
    }
    let capture = crate::replay::Capture::open(&args.capture, args.can)?;
    // Stage 2 applies the unit's newest stored stage-1 parameters.
    let serial = capture.serial_number().map_or(cfg.imu.serial_number.clone(), str::to_string);
    let stage1 = match args.stage1.as_str() {
        "latest" => crate::cli::stage1::stage1_for(&cfg, &serial)?,
        "none" => None,
        file => Some(crate::stage1::store::load_for_unit(std::path::Path::new(file), &serial)?),
    };
    let passes = args.passes.unwrap_or(cfg.filter.passes).max(1);
    let mut warnings = Vec::new();
    // On a terminal: a bar over both passes, with the current sigmas.
    let bar = super::progress::StatusBar::stdout();
    let capture_s = capture_duration_s(&cfg, &args.capture, args.can);
    let started = std::time::Instant::now();
    let mut sigma = String::new();
    let mut on_event = |pass: u32, e: &Event| match e {
        Event::Warning { t_s, message } if pass == passes => warnings.push(format!("t = {t_s:.1} s: {message}")),
        Event::Estimate { estimate, .. } => sigma = super::run::sigma_summary(estimate),
        Event::Progress { t_s, .. } if bar.is_drawn() => {
            let done_s = f64::from(pass - 1) * capture_s + t_s;
            let what = format!("replay pass {pass}/{passes}");
            let (fraction, status) =
                super::progress::over_imu_time(&what, done_s, capture_s * f64::from(passes), started);
            let detail = if sigma.is_empty() { String::new() } else { format!("1-sigma {sigma}") };
            bar.set(fraction, &status, &detail);
        }
        _ => {}
    };
    let result =
        crate::replay::stage2(&cfg, &capture, stage1.as_ref().map(|r| r.params()), passes, &mut on_event, &|| {});
    bar.clear();
    let result = result?;
    let mut result = result;
    result.run.insert("config_digest".into(), serde_json::json!(cfg.digest()));
    if let Some(r) = &stage1 {
        r.mark_applied(&mut result);
    }
    std::fs::write(&args.out, result.to_json_pretty()).with_context(|| format!("writing {}", args.out.display()))?;
    if !crate::cli::quiet() {
        for w in &warnings {
            println!("warning: {w}");
        }
        match (&stage1, args.stage1.as_str()) {
            (None, "none") => println!("stage-1 compensation: none (--stage1 none)"),
            _ => println!("{}", crate::cli::stage1::applied_line(stage1.as_ref())),
        }
        print!("{}", summary(&result));
        println!("result written to {}", args.out.display());
    }
    Ok(ExitCode::from(super::exit::of_spec(&crate::report::spec_failures(&result, &cfg.spec))))
}

/// The capture's IMU time, about: its size over the bytes of one sample
/// (a serial frame, or three candump lines) at the unit's rate. Only the
/// progress bar uses it.
fn capture_duration_s(cfg: &Config, capture: &std::path::Path, can: bool) -> f64 {
    let bytes_per_sample = if can { 3.03 * 45.0 } else { station_drivers::imu::frame::SAMPLE_FRAME_LEN as f64 };
    let bytes = std::fs::metadata(capture).map(|m| m.len()).unwrap_or(0) as f64;
    bytes / bytes_per_sample / cfg.imu.sample_rate_hz.max(1.0)
}

/// The human summary: the result table of `station run`, then the
/// observability table.
pub fn summary(r: &CalibrationResult) -> String {
    let mut s = super::run::result_table(r);
    s.push_str(&observability_of(r));
    s
}
