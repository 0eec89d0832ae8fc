//! `station verify CAPTURE --comp FILE`: the navigation acceptance test
//! (docs/verify.md): align on the capture's first still minutes, navigate
//! free-inertially over the rest with the compensation applied, and report
//! the drift rate, CEP and velocity error beside what the file's sigmas
//! predict. `--no-comp` runs the same without it, for comparison.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::export::{Compensation, COMP_FORMAT};
use crate::verify::Verification;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A static capture of the unit on its mount: raw serial bytes (docs/icd.md section 1), or a candump log with --can.
    pub capture: PathBuf,
    /// The compensation file (station.comp/1 or /2: `station results export RUN --format comp`).
    #[arg(long, required_unless_present = "no_comp")]
    pub comp: Option<PathBuf>,
    /// Navigate with the raw outputs, no compensation (for comparison).
    #[arg(long)]
    pub no_comp: bool,
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (station.verify/1) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write verify.json and position_error.svg into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The capture is a candump log (docs/icd.md section 2).
    #[arg(long)]
    pub can: bool,
}

/// Read and parse a compensation file, saying what to do when it is not one.
pub fn load_comp(path: &std::path::Path) -> anyhow::Result<Compensation> {
    let text = std::fs::read(path).with_context(|| {
        format!(
            "cannot read the compensation file {}: write one with `station results export RUN --format comp --out FILE`",
            path.display()
        )
    })?;
    let text = String::from_utf8(text).map_err(|_| {
        anyhow::anyhow!("{} is not a compensation file (not text): --comp wants a {COMP_FORMAT} file", path.display())
    })?;
    Compensation::parse(&text).map_err(|e| {
        anyhow::anyhow!(
            "{} is not a usable {COMP_FORMAT} file ({e}): export it with `station results export RUN --format comp`",
            path.display()
        )
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    let comp = match (&args.comp, args.no_comp) {
        (_, true) => None,
        (Some(p), false) => Some(load_comp(p)?),
        (None, false) => anyhow::bail!("--comp FILE is needed (or --no-comp)"),
    };
    let capture = crate::replay::Capture::open(&args.capture, args.can)?;
    let cfg = capture.config_for(&cfg);
    let mismatch = match (&comp, capture.serial_number()) {
        (Some(c), Some(sn)) if c.serial_number != sn => Some(format!(
            "the compensation file is for serial number '{}', the capture is of '{}'",
            super::printable(&c.serial_number),
            super::printable(sn)
        )),
        _ => None,
    };
    let started = std::time::Instant::now();
    let mut read_error = None;
    let samples = capture.samples(&cfg)?.map_while(|s| match s {
        Ok(s) => Some(s),
        Err(e) => {
            read_error = Some(e);
            None
        }
    });
    let verification = crate::verify::verify_samples(&cfg, comp, samples);
    if let Some(e) = read_error {
        // A read error ends the stream: never a verification of part of it.
        anyhow::bail!("reading {}: {e}", args.capture.display());
    }
    let mut v = verification.with_context(|| format!("verify {}", args.capture.display()))?;
    if let Some(m) = mismatch {
        tracing::warn!("{m}");
        v.notes.push(m);
    }
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
        };
        write("verify.json", &serde_json::to_string_pretty(&v)?)?;
        let svg = crate::verify::plot::position_error_figure(&v).map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        write("position_error.svg", &svg)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !super::quiet() {
        print!("{}", table(&v));
        println!("verified in {:.1} s", started.elapsed().as_secs_f64());
        if let Some(dir) = &args.out {
            println!("written: {}/verify.json, position_error.svg", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The text report.
pub fn table(v: &Verification) -> String {
    use std::fmt::Write as _;
    let m = &v.metrics;
    let mut s = String::new();
    let comp = match &v.comp_serial_number {
        Some(sn) => format!("compensation of {}", super::printable(sn)),
        None => "no compensation".into(),
    };
    let _ = writeln!(
        s,
        "aligned over {:.0} s (to capture time {:.0} s): heading {:.3} deg, x elevation {:.4} deg, y elevation {:.4} deg",
        v.align_s, v.align_end_t_s, v.heading_deg, v.x_elevation_deg, v.y_elevation_deg
    );
    let _ = writeln!(s, "free-inertial navigation for {:.1} min, {comp}", m.duration_s / 60.0);
    let _ = writeln!(s, "  drift rate (least-squares slope of radial error)  {:.4} nmi/h", m.drift_nmi_h);
    let _ = writeln!(s, "  CEP (median radial error)                         {:.1} m", m.cep_m);
    let _ = writeln!(s, "  radial error: final {:.1} m, max {:.1} m", m.final_radial_error_m, m.max_radial_error_m);
    let _ = writeln!(
        s,
        "  velocity error: rms {:.3} m/s, max {:.3} m/s",
        m.velocity_error_rms_m_s, m.velocity_error_max_m_s
    );
    match &v.prediction {
        Some(p) => {
            let _ = writeln!(
                s,
                "predicted from the file's sigmas ({} Monte Carlo runs; gyro bias sigma {:.4} {:.4} {:.4} deg/h, ARW {} deg/sqrt(h)):",
                p.runs, p.gyro_bias_sigma_deg_h[0], p.gyro_bias_sigma_deg_h[1], p.gyro_bias_sigma_deg_h[2], p.arw_deg_rth
            );
            let _ = writeln!(
                s,
                "  drift {:.4} nmi/h (95 %: {:.4} to {:.4}); CEP {:.1} m (95 %: {:.1} to {:.1})",
                p.drift_nmi_h_median,
                p.drift_nmi_h_interval[0],
                p.drift_nmi_h_interval[1],
                p.cep_m_median,
                p.cep_m_interval[0],
                p.cep_m_interval[1]
            );
            let verdict = if v.within_prediction == Some(true) {
                "within the prediction"
            } else {
                "OUTSIDE the prediction: the compensation or its sigmas do not describe this unit now"
            };
            let _ = writeln!(s, "  measured {:.4} nmi/h: {verdict}", m.drift_nmi_h);
        }
        None => {
            let _ = writeln!(s, "no prediction without a compensation file");
        }
    }
    for n in &v.notes {
        let _ = writeln!(s, "note: {}", super::printable(n));
    }
    s
}

/// The text of a stored verification (`station run --stage verify`,
/// `station results show`).
pub fn run_verification_text(v: &crate::verify::station::RunVerification) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let c = &v.verified;
    let _ = writeln!(
        s,
        "verification of the stage-2 calibration of run {} (station {}, {} to {}), on {:.1} min recorded still",
        c.run,
        super::printable(&c.station),
        c.started,
        c.ended.as_deref().unwrap_or("-"),
        v.recorded_s / 60.0
    );
    s += &table(&v.with_comp);
    let m = &v.without_comp.metrics;
    let _ = writeln!(
        s,
        "without the compensation: drift {:.4} nmi/h, CEP {:.1} m, final radial error {:.1} m ({:.1} times the drift with it)",
        m.drift_nmi_h,
        m.cep_m,
        m.final_radial_error_m,
        v.improvement()
    );
    let _ = writeln!(s, "{}", v.rule_text());
    s
}
