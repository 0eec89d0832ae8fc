//! `station noise CAPTURE`: the unit's noise from the still stretches of a
//! capture (docs/noise.md): Allan deviation per gyro and accelerometer, the
//! IEEE 952 terms with their confidence intervals, and log-log plots.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::noise::{Estimate, NoiseAnalysis};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture: raw serial bytes (docs/icd.md section 1), or a candump log with --can.
    pub capture: PathBuf,
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write noise.json, gyro_allan.svg and accel_allan.svg into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The capture is a candump log (docs/icd.md section 2).
    #[arg(long)]
    pub can: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    let capture = crate::replay::Capture::open(&args.capture, args.can)?;
    let cfg = capture.config_for(&cfg);
    let started = std::time::Instant::now();
    let mut read_error = None;
    let samples = capture.samples(&cfg)?.map_while(|s| match s {
        Ok(s) => Some(s),
        Err(e) => {
            read_error = Some(e);
            None
        }
    });
    let analysis = crate::noise::analyse_samples(&cfg, samples);
    if let Some(e) = read_error {
        // A read error ends the stream: never a short analysis.
        anyhow::bail!("reading {}: {e}", args.capture.display());
    }
    let analysis = analysis.with_context(|| format!("noise of {}", args.capture.display()))?;
    let json = analysis.to_json();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
        };
        write("noise.json", &serde_json::to_string_pretty(&json)?)?;
        let svg = |t, title, unit| {
            crate::noise::plot::allan_figure(t, analysis.window_s, title, unit)
                .map_err(|e| anyhow::anyhow!("plot: {e}"))
        };
        write("gyro_allan.svg", &svg(&analysis.gyro, "Gyro Allan deviation", "deg/h")?)?;
        write("accel_allan.svg", &svg(&analysis.accel, "Accelerometer Allan deviation", "ug")?)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}", table(&analysis));
        println!("analysed in {:.1} s", started.elapsed().as_secs_f64());
        if let Some(dir) = &args.out {
            println!("written: {}/noise.json, gyro_allan.svg, accel_allan.svg", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn cell(e: &Estimate, a: usize) -> String {
    let (lo, hi) = e.interval[a];
    if !crate::noise::is_positive(e.value[a]) {
        // Its JSON interval [0, u]: u is what records without the term show.
        return "not found in this record".to_string();
    }
    let hi = hi.map_or("unbounded".to_string(), |h| format!("{h:.4}"));
    format!("{:.4} [{lo:.4}, {hi}]", e.value[a])
}

/// The text table: each term per axis with its interval, and what the
/// record length reaches.
pub fn table(n: &NoiseAnalysis) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "still: {:.0} s in {} stretch(es) (angle averaged over {:.2} s; {:.0} % intervals)",
        n.still_s,
        n.stretches.len(),
        n.window_s,
        100.0 * n.confidence
    );
    let rows = [
        ("angle random walk", "deg/sqrt(h)", Some(n.arw_deg_rth())),
        ("gyro bias instability", "deg/h", Some(n.gyro_bias_instability_deg_h())),
        ("gyro rate random walk", "deg/h/sqrt(h)", n.gyro_rate_random_walk_deg_h_rth()),
        ("velocity random walk", "ug/sqrt(Hz)", Some(n.vrw_ug_rthz())),
        ("accel bias instability", "ug", Some(n.accel_bias_instability_ug())),
        ("accel rate random walk", "ug/sqrt(h)", n.accel_rate_random_walk_ug_rth()),
    ];
    for (name, unit, e) in &rows {
        let Some(e) = e else {
            let _ = writeln!(
                s,
                "{name} ({unit}): not fitted: the longest tau is {:.0} s, below noise.rrw_min_tau_s",
                n.gyro.max_tau_s
            );
            continue;
        };
        let _ = writeln!(s, "{name} ({unit}):");
        for (a, ax) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(s, "  {ax}  {}", cell(e, a));
        }
        match (e.relative_half_width(), e.record_for_10_percent_s(n.still_s)) {
            (Some(w), Some(need)) => {
                let _ = writeln!(
                    s,
                    "  this record: +-{:.0} %; +-10 % needs about {:.0} min of still record",
                    100.0 * w,
                    need / 60.0
                );
            }
            _ if e.value.iter().any(|v| !crate::noise::is_positive(*v)) => {
                let _ = writeln!(s, "  not found on every axis in this record (0 is its lower end)");
            }
            _ => {
                let _ = writeln!(s, "  this record cannot bound it from above on every axis: record longer");
            }
        }
    }
    let q = n.gyro_bounded_angle_noise_arcsec();
    let qa = n.gyro_averaged_angle_noise_arcsec();
    let _ = writeln!(
        s,
        "gyro bounded angle noise (vibration + quantisation), arcsec: {:.2} {:.2} {:.2}; after averaging: {:.3} {:.3} {:.3}",
        q[0], q[1], q[2], qa[0], qa[1], qa[2]
    );
    s
}
