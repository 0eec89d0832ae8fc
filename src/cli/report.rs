//! `station report`: the calibration certificate of a run (HTML and Markdown).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use crate::report::render_with;

use super::source::{resolve, Source};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A run id from the store (`station results list`), or a result file (RESULT.json).
    pub run: String,
    /// Write report.html, report.md and the plots (SVG) here
    /// (default: var/reports/<run id or file name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The station config, for the [spec] limits (default: ./station.toml when present, else the built-in limits).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The station's name on the certificate (when the run did not record it).
    #[arg(long)]
    pub station: Option<String>,
    /// The operator on the certificate (when the run did not record it).
    #[arg(long)]
    pub operator: Option<String>,
}

/// Write the report of `src` under `dir`; returns the HTML path and whether it passed.
pub fn write_report(src: &Source, dir: &Path) -> anyhow::Result<(PathBuf, bool)> {
    let report = render_with(&src.result, &src.spec, &src.meta, src.verification.as_ref())?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let html = dir.join("report.html");
    std::fs::write(&html, &report.html).with_context(|| format!("cannot write {}", html.display()))?;
    let md = dir.join("report.md");
    std::fs::write(&md, &report.markdown).with_context(|| format!("cannot write {}", md.display()))?;
    for f in &report.figures {
        let p = dir.join(&f.file);
        std::fs::write(&p, &f.svg).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok((html, report.passed))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    let mut src = resolve(&args.run, &cfg, args.config.is_some())?;
    if let Some(s) = &args.station {
        src.meta.push("Station", s.clone());
    }
    if let Some(o) = &args.operator {
        src.meta.push("Operator", o.clone());
    }
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("var/reports").join(&src.name));
    let (html, passed) = write_report(&src, &dir)?;
    println!("{}", html.display());
    println!("{}", dir.join("report.md").display());
    println!(
        "{} {}: {}",
        src.result.imu.model,
        src.result.imu.serial_number,
        if passed { "PASS" } else { "FAIL (see the report)" }
    );
    Ok(ExitCode::from(if passed { super::exit::SUCCESS } else { super::exit::OUT_OF_SPEC }))
}
