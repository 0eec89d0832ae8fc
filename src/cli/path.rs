//! `station path`: check a path before it is run.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::engine::observability_of;
use crate::path::predict::predict_sigmas_with_progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Covariance-only analysis of the configured path: the filter run on
    /// the path's ideal motion with the configured noise (imu.arw_deg_rth,
    /// imu.vrw_ug_rthz), no data. Prints the predicted 1-sigma and the
    /// observability per step; exits 3 (README, "Exit codes") if a state is left unobservable.
    Check {
        #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
        config: Option<PathBuf>,
        /// Write the prediction (ICD result schema, zero estimates) here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Command::Check { config, out } => {
            let cfg = super::locate::load_config(config.as_deref())?;
            // On a terminal: a bar over the path's nominal time.
            let bar = super::progress::StatusBar::stdout();
            let total_s = match cfg.check().is_empty() {
                true => crate::path::nominal_duration_s(&crate::path::compile(&cfg.path, &cfg.table)),
                false => 0.0,
            };
            let started = std::time::Instant::now();
            let p = predict_sigmas_with_progress(&cfg, &mut |t_s| {
                let what = format!("path check {:.0} of {:.0} s", t_s, total_s);
                let (fraction, status) = super::progress::over_imu_time(&what, t_s, total_s, started);
                bar.set(fraction, &status, "");
            });
            bar.clear();
            let p = p?;
            println!(
                "path \"{}\": nominal {:.0} s of motion and dwells, {} steps found in its motion",
                cfg.path.name, p.duration_s, p.steps_found
            );
            println!(
                "predicted 1-sigma (ARW {} deg/sqrt(h), VRW {} ug/sqrt(Hz)):",
                cfg.imu.arw_deg_rth, cfg.imu.vrw_ug_rthz
            );
            for o in &p.observability {
                // Two significant digits whatever the unit (an accel bias is ~4e-6 m/s^2).
                let d = crate::report::decimals_for(o.sigma);
                println!("  {:8} {:>12} {}", o.state, format!("{:.d$}", o.sigma), o.unit);
            }
            print!("{}", observability_of(&p.result));
            if let Some(out) = out {
                std::fs::write(&out, p.result.to_json_pretty())?;
            }
            if p.observability.iter().any(|o| !o.observable) {
                println!("the path leaves a state unobservable");
                return Ok(ExitCode::from(super::exit::OUT_OF_SPEC));
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
