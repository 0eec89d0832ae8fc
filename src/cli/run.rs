//! `station run`: the whole calibration in the foreground.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use crate::config::Config;
use crate::result::CalibrationResult;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The config file (default: ./station.toml, or the built-in defaults when there is none).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `accel`: stage 1 (the `[stage1]` multi-position test; stores the
    /// parameters for the unit). `gyro` (default): stage 2.
    #[arg(long, value_enum, default_value = "gyro")]
    pub stage: crate::stage1::cli::StageArg,
    /// The unit's serial number (default: imu.serial_number).
    #[arg(long)]
    pub serial: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = load_config(args.config.as_deref())?;
    if args.stage == crate::stage1::cli::StageArg::Accel {
        return crate::stage1::cli::run_cmd(&cfg, args.serial.as_deref());
    }
    anyhow::bail!("`station run` (stage 2) is not built yet")
}

/// `--config FILE`, else `./station.toml` when present, else the defaults
/// (the simulated station).
pub fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    match path {
        Some(p) => Config::load(p).with_context(|| format!("config {}", p.display())),
        None => {
            let p = Path::new("station.toml");
            if p.exists() {
                Ok(Config::load(p)?)
            } else {
                tracing::info!("no ./station.toml: using the built-in defaults (the simulated station)");
                Ok(Config::default())
            }
        }
    }
}

/// The result as a text table with 1-sigma, in the paper's units.
pub fn result_table(r: &CalibrationResult) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{} {}", r.imu.model, r.imu.serial_number);
    if let Some(g) = &r.gyro {
        let _ = writeln!(s, "  {:<28} {:>12} {:>12}", "gyro", "estimate", "1-sigma");
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12.5} {:>12.5}",
                format!("bias {ax} (deg/h)"),
                g.bias_deg_h[i],
                g.bias_sigma_deg_h[i]
            );
        }
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12.3} {:>12.3}",
                format!("scale factor {ax} (ppm)"),
                g.scale_factor_ppm[i],
                g.scale_factor_sigma_ppm[i]
            );
        }
        let (m, ms) = (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array());
        for (i, k) in crate::result::Misalignment::KEYS.iter().enumerate() {
            let _ = writeln!(s, "  {:<28} {:>12.3} {:>12.3}", format!("misalignment {k} (arcsec)"), m[i], ms[i]);
        }
    }
    if let Some(a) = &r.accel {
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12.3e} {:>12.3e}",
                format!("accel bias {ax} (m/s^2)"),
                a.bias_m_s2[i],
                a.bias_sigma_m_s2[i]
            );
        }
    }
    if let Some(a) = &r.accel_stage1 {
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12.3e} {:>12.3e}",
                format!("accel bias {ax} (m/s^2)"),
                a.bias_m_s2[i],
                a.bias_sigma_m_s2[i]
            );
        }
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12.3} {:>12.3}",
                format!("accel scale factor {ax} (ppm)"),
                a.scale_factor_ppm[i],
                a.scale_factor_sigma_ppm[i]
            );
        }
    }
    s
}
