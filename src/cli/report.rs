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
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Judge the run by the [spec] limits of this config file instead of
    /// those of the run's own config snapshot (a result file: instead of the
    /// station config's).
    #[arg(long, value_name = "FILE")]
    pub spec: Option<PathBuf>,
    /// The station's name on the certificate, for a run that did not record
    /// one (a recorded name is never replaced).
    #[arg(long)]
    pub station: Option<String>,
    /// The operator on the certificate, for a run that did not record one
    /// (runs record it with `station run --operator`; a recorded name is
    /// never replaced).
    #[arg(long)]
    pub operator: Option<String>,
}

/// `given` on the certificate as `label` when the run recorded none (in the
/// store's row or the result's `run.<key>`); what a run recorded stands.
fn fill_unrecorded(src: &mut Source, label: &str, key: &str, given: Option<&str>) {
    let Some(given) = given else { return };
    let recorded = src
        .meta
        .entries
        .iter()
        .find(|(k, _)| k == label)
        .map(|(_, v)| v.clone())
        .or_else(|| src.result.run.get(key).and_then(|v| v.as_str()).map(str::to_string));
    match recorded {
        None => src.meta.push(label, given),
        Some(r) if r != given => eprintln!(
            "warning: the run recorded {key} {:?}; the certificate shows that, not --{key} {:?}",
            super::printable(&r),
            super::printable(given)
        ),
        Some(_) => {}
    }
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
    let spec = super::source::load_spec(args.spec.as_deref())?;
    let mut src = resolve(&args.run, &cfg, spec.as_ref())?;
    fill_unrecorded(&mut src, "Station", "station", args.station.as_deref());
    fill_unrecorded(&mut src, "Operator", "operator", args.operator.as_deref());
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
