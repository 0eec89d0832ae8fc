//! `station replay`: run the engine over a capture and write the result.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use station_drivers::imu::capture::{CaptureFormat, CaptureMeta};

use crate::capture_samples::CaptureSamples;
use crate::config::Config;
use crate::engine::{observability_of, Event};
use crate::result::CalibrationResult;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture: raw serial bytes (ICD section 1), or a candump log with --can.
    pub capture: PathBuf,
    /// The station config the capture was made with (imu, site, filter).
    #[arg(long)]
    pub config: PathBuf,
    /// Where to write the result (ICD section 5 JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// The capture is a candump log (ICD section 2).
    #[arg(long)]
    pub can: bool,
    /// Passes over the capture (default: filter.passes, 2): pass n+1 applies
    /// pass n's estimates as compensation.
    #[arg(long)]
    pub passes: Option<u32>,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
    /// `accel`: stage 1 over a multi-position recording (its sidecar carries
    /// the table-reported positions). `gyro` (default): stage 2, applying the
    /// newest stored stage-1 record of the unit.
    #[arg(long, value_enum, default_value = "gyro")]
    pub stage: crate::stage1::cli::StageArg,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(&args.config)?;
    if args.stage == crate::stage1::cli::StageArg::Accel {
        return crate::stage1::cli::replay_cmd(&cfg, &args.capture, &args.out, args.quiet);
    }
    let meta = CaptureMeta::load_for(&args.capture).ok().flatten();
    // Stage 2 applies the unit's newest stored stage-1 parameters.
    let serial = meta.as_ref().map_or(cfg.imu.serial_number.clone(), |m| m.unit.serial_number.clone());
    let stage1 = crate::stage1::cli::stage1_for(&cfg, &serial)?;
    let can = args.can || meta.as_ref().is_some_and(|m| m.format == CaptureFormat::Candump);
    let mut cfg = cfg;
    if can {
        // A candump capture came over CAN whatever the config's live interface
        // is: the unit stripped its dither (ICD section 2), so the default
        // becomes no stripping unless `interface.strip_dither` says otherwise.
        cfg.interface.kind = crate::config::InterfaceKind::Can;
    }
    let passes = args.passes.unwrap_or(cfg.filter.passes).max(1);
    let error = std::rc::Rc::new(std::cell::RefCell::new(None));
    let mut warnings = Vec::new();
    let mut lost_last = 0;
    // The last pass's convergence history goes into the result (run.convergence).
    let result = crate::report::calibrate_recorded(
        &cfg,
        stage1.as_ref().map(|r| r.params()),
        passes,
        |_pass| {
            let can = can.then_some((cfg.interface.can.id_base, cfg.imu.sample_rate_hz));
            CaptureSamples::open(&args.capture, can, error.clone())
        },
        &mut |pass, e| match e {
            Event::Warning { t_s, message } if pass == passes => warnings.push(format!("t = {t_s:.1} s: {message}")),
            Event::Progress { lost_samples, .. } => lost_last = *lost_samples,
            _ => {}
        },
    )
    .with_context(|| format!("replaying {}", args.capture.display()))?;
    if let Some(e) = error.borrow().as_ref() {
        anyhow::bail!("reading {}: {e}", args.capture.display());
    }
    let _ = lost_last;
    let mut result = result;
    result.run.insert("capture".into(), serde_json::json!(args.capture.display().to_string()));
    result.run.insert("config_digest".into(), serde_json::json!(cfg.digest()));
    if let Some(r) = &stage1 {
        r.mark_applied(&mut result);
    }
    std::fs::write(&args.out, result.to_json_pretty()).with_context(|| format!("writing {}", args.out.display()))?;
    if !args.quiet {
        for w in &warnings {
            println!("warning: {w}");
        }
        println!("{}", crate::stage1::cli::applied_line(stage1.as_ref()));
        print!("{}", summary(&result));
        println!("result written to {}", args.out.display());
    }
    Ok(ExitCode::from(super::exit::of_spec(&crate::report::spec_failures(&result, &cfg.spec))))
}

/// The human summary: the result table of `station run`, then the
/// observability table.
pub fn summary(r: &CalibrationResult) -> String {
    let mut s = super::run::result_table(r);
    s.push_str(&observability_of(r));
    s
}
