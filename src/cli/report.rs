//! `station report`: the calibration certificate of a run (HTML and Markdown).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use crate::config::Config;
use crate::report::{render, RunMeta};
use crate::result::CalibrationResult;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A run id from the store, or a result file (RESULT.json).
    pub run: String,
    /// Write report.html, report.md and the plots (SVG) here
    /// (default: var/reports/<run id or file name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The station config, for the [spec] limits (default: ./station.toml when present, else the built-in limits).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The config named on the command line, or ./station.toml, or the defaults.
pub fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    match path {
        Some(p) => Ok(Config::load(p)?),
        None if Path::new("station.toml").exists() => Ok(Config::load(Path::new("station.toml"))?),
        None => Ok(Config::default()),
    }
}

/// Read a result file (ICD section 5).
pub fn read_result(path: &Path) -> anyhow::Result<CalibrationResult> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read result file {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| {
        format!("{} is not a station result file (ICD section 5, schema station.result/1)", path.display())
    })
}

/// A result to report on: a file when `run` names one, else a run in the store.
pub struct Source {
    pub result: CalibrationResult,
    pub meta: RunMeta,
    /// For the default output directory.
    pub name: String,
}

pub fn resolve(run: &str, _cfg: &Config) -> anyhow::Result<Source> {
    let p = Path::new(run);
    if p.is_file() {
        let result = read_result(p)?;
        let mut meta = RunMeta::default();
        meta.push("Result file", p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let name = p.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "result".into());
        return Ok(Source { result, meta, name });
    }
    anyhow::bail!(
        "'{run}' is not a result file, and the run store is not available in this build: pass a RESULT.json path"
    )
}

/// Write the report of `src` under `dir`; returns the HTML path and whether it passed.
pub fn write_report(src: &Source, cfg: &Config, dir: &Path) -> anyhow::Result<(PathBuf, bool)> {
    let report = render(&src.result, &cfg.spec, &src.meta)?;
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
    let cfg = load_config(args.config.as_deref())?;
    let src = resolve(&args.run, &cfg)?;
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("var/reports").join(&src.name));
    let (html, passed) = write_report(&src, &cfg, &dir)?;
    println!("{}", html.display());
    println!("{}", dir.join("report.md").display());
    println!(
        "{} {}: {}",
        src.result.imu.model,
        src.result.imu.serial_number,
        if passed { "PASS" } else { "FAIL (see the report)" }
    );
    Ok(ExitCode::SUCCESS)
}
