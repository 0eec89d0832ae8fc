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
    Ok(ExitCode::SUCCESS)
}

fn num(v: f64, width: usize, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:>width$.prec$}")
    } else {
        format!("{:>width$}", "unobservable")
    }
}

/// The human summary: parameters with 1-sigma, then the observability table.
#[allow(clippy::needless_range_loop)] // k indexes several parallel arrays
pub fn summary(r: &CalibrationResult) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let (Some(g), Some(a)) = (r.gyro.as_ref(), r.accel.as_ref()) else {
        return "no stage-2 result\n".into();
    };
    let _ = writeln!(s, "{:<14} {:>14} {:>12}  unit", "parameter", "estimate", "1-sigma");
    let axes = ["x", "y", "z"];
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<14} {} {}  deg/h",
            format!("gyro bias {}", axes[k]),
            num(g.bias_deg_h[k], 14, 5),
            num(g.bias_sigma_deg_h[k], 12, 5)
        );
    }
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<14} {} {}  ppm",
            format!("gyro sf {}", axes[k]),
            num(g.scale_factor_ppm[k], 14, 3),
            num(g.scale_factor_sigma_ppm[k], 12, 3)
        );
    }
    let (m, ms) = (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array());
    for k in 0..6 {
        let key = crate::result::Misalignment::KEYS[k];
        let _ = writeln!(s, "{:<14} {} {}  arcsec", format!("gyro mis {key}"), num(m[k], 14, 3), num(ms[k], 12, 3));
    }
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<14} {} {}  m/s^2",
            format!("accel bias {}", axes[k]),
            num(a.bias_m_s2[k], 14, 7),
            num(a.bias_sigma_m_s2[k], 12, 7)
        );
    }
    s.push_str(&observability_of(r));
    s
}
