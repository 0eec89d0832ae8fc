//! `station run`: the whole calibration in the foreground.

use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use super::exit;
use crate::config::Config;
use crate::control::hub::ControlCommand;
use crate::control::{Hub, Message, Progress, RunMode, Stage};
use crate::daemon::{JobSpec, Station};
use crate::result::{CalibrationResult, UnitIdent};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum StageArg {
    /// Stage 2: gyros, absorbers fitted.
    Gyro,
    /// Stage 1: accelerometers, rigid mount.
    Accel,
    /// The navigation acceptance test: a static capture of `verify.duration_s`
    /// on the mount, navigated with the unit's newest stage-2 compensation.
    Verify,
}

impl StageArg {
    pub fn stage(self) -> Stage {
        match self {
            StageArg::Gyro => Stage::Gyro,
            StageArg::Accel => Stage::Accel,
            StageArg::Verify => Stage::Verify,
        }
    }
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    Table,
    Operator,
    Mixed,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "gyro")]
    pub stage: StageArg,
    /// Who turns the unit (default: from table.kind and the path).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// The unit's serial number (default: imu.serial_number).
    #[arg(long)]
    pub serial: Option<String>,
    /// Confirm operator prompts automatically once the unit is still again
    /// (dry runs on the simulator, whose simulated operator does the turning).
    #[arg(long)]
    pub yes: bool,
    /// Run a path even when the covariance analysis (`station path check`)
    /// says it leaves a parameter unobservable.
    #[arg(long)]
    pub allow_unobservable: bool,
    /// Who runs the calibration: stored with the run (`run.operator` in the
    /// result) and printed on the certificate.
    #[arg(long, value_name = "NAME")]
    pub operator: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Some(serial) = &args.serial {
        if let Err(e) = crate::result::check_serial_number(serial) {
            eprintln!("error: --serial: {e}");
            return Ok(ExitCode::from(exit::USAGE));
        }
    }
    if let Some(Err(e)) = args.operator.as_deref().map(crate::daemon::check_operator_name) {
        eprintln!("error: --operator: {e}");
        return Ok(ExitCode::from(exit::USAGE));
    }
    let cfg = super::locate::load_config(args.config.as_deref())?;
    // Stage 2's path is checked for observability; stage 1's positions are
    // checked by the station before it starts (`[stage1]`).
    if matches!(args.stage, StageArg::Gyro) {
        refuse_unobservable_path(&cfg, args.allow_unobservable)?;
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(foreground(cfg, args))
}

/// Check the path before it is run (the covariance analysis of `station
/// path check`, no data): a path that cannot observe a parameter is refused
/// unless `allow` says to run it anyway.
fn refuse_unobservable_path(cfg: &Config, allow: bool) -> anyhow::Result<()> {
    let prediction = crate::path::predict::predict_sigmas(cfg).context("checking the path before running it")?;
    let blind: Vec<&str> = prediction.observability.iter().filter(|o| !o.observable).map(|o| o.state).collect();
    if blind.is_empty() {
        return Ok(());
    }
    if allow {
        tracing::warn!("the path leaves {} unobservable; running it anyway (--allow-unobservable)", blind.join(", "));
        return Ok(());
    }
    anyhow::bail!(
        "the path \"{}\" leaves {} unobservable (see `station path check`): add turns that excite them, \
         or run it anyway with --allow-unobservable",
        cfg.path.name,
        blind.join(", ")
    )
}

/// SIGTERM and SIGINT cancel `token` (the run stops safely and is marked interrupted).
pub fn on_signals(token: CancellationToken) -> anyhow::Result<()> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    tokio::spawn(async move {
        let which = tokio::select! { _ = term.recv() => "SIGTERM", _ = int.recv() => "SIGINT" };
        tracing::warn!("{which}: stopping safely (table off, capture flushed, run marked interrupted)");
        token.cancel();
    });
    Ok(())
}

async fn foreground(cfg: Config, args: Args) -> anyhow::Result<ExitCode> {
    let shutdown = CancellationToken::new();
    on_signals(shutdown.clone())?;
    let (hub, mut commands) = Hub::new();
    let mut station = Station::open(cfg.clone(), hub.clone())?;
    station.auto_confirm = args.yes;
    let abort = CancellationToken::new();
    // The control socket serves watchers (and confirm/abort) of this run too.
    let server = match crate::control::server::bind(&cfg.control.socket) {
        Ok(l) => Some(tokio::spawn(crate::control::server::serve(
            l,
            cfg.control.socket.clone(),
            hub.clone(),
            shutdown.child_token(),
        ))),
        Err(e) => {
            tracing::warn!("no control socket for this run: {e}");
            None
        }
    };
    // The page (`[web]`), when configured: follows this run, confirms its prompts.
    let web = crate::web::start(&cfg, hub.clone(), station.store.clone(), shutdown.child_token()).await?;
    if let Some(w) = &web {
        eprintln!("web page: http://{}/", w.addr);
    }
    let server_stop = CancellationToken::new();
    {
        let abort = abort.clone();
        tokio::spawn(async move {
            while let Some(cmd) = commands.recv().await {
                match cmd {
                    ControlCommand::Start(_, reply) => {
                        let _ = reply.send(Err(
                            "this station is running a foreground `station run`; start is not available".into(),
                        ));
                    }
                    ControlCommand::Abort(_, reply) => {
                        abort.cancel();
                        let _ = reply.send(Err("aborting the foreground run".into()));
                    }
                }
            }
        });
    }
    let printer = tokio::spawn(print_events(hub.clone(), std::io::stdout().is_terminal()));
    spawn_stdin_confirm(hub.clone());
    let spec = JobSpec {
        stage: args.stage.stage(),
        mode: args.mode.map(|m| match m {
            ModeArg::Table => RunMode::Table,
            ModeArg::Operator => RunMode::Operator,
            ModeArg::Mixed => RunMode::Mixed,
        }),
        unit: UnitIdent {
            model: cfg.imu.model.clone(),
            serial_number: args.serial.clone().unwrap_or_else(|| cfg.imu.serial_number.clone()),
        },
        operator: args.operator.clone(),
    };
    let rr = station.run_job(spec, abort, shutdown.clone()).await;
    server_stop.cancel();
    // Let the printer show the result event, then stop it.
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    printer.abort();
    // The bar is cleared (dropped with the printer) before the result is printed.
    let _ = printer.await;
    shutdown.cancel();
    if let Some(s) = server {
        let _ = s.await;
    }
    if let Some(w) = web {
        let _ = w.task.await;
    }
    println!();
    match rr.status.as_str() {
        "completed" => {
            match &rr.result {
                // -q: the status lines below only.
                Some(_) if crate::cli::quiet() => {}
                Some(r) if crate::verify::station::RunVerification::of_result(r).is_some() => {
                    if let Some(v) = crate::verify::station::RunVerification::of_result(r) {
                        print!("{}", crate::cli::verify::run_verification_text(&v));
                    }
                }
                Some(r) if r.accel_stage1.is_some() => {
                    print!("{}", crate::cli::stage1::result_text(r));
                    match crate::cli::stage1::stored_record(&cfg, r) {
                        Ok(rec) => {
                            println!("stage-1 parameters stored for {}: {}", r.imu.serial_number, rec.describe())
                        }
                        Err(e) => println!("stage-1 parameters NOT found in the store: {e:#}"),
                    }
                }
                Some(r) => {
                    print!("{}", result_table(r));
                    // The simulator knows the answer: how close is it?
                    if cfg.interface.kind == crate::config::InterfaceKind::Sim {
                        print!("{}", truth_table(r, &crate::simrun::truth(&cfg)));
                    }
                    println!("{}", crate::cli::stage1::applied_line_of(r));
                }
                None => {}
            }
            println!("run {}: completed", rr.run);
            if let Some(note) = &rr.reason {
                println!("!!! {note}");
            }
            if let Some(p) = &rr.result_path {
                println!("result file: {p}");
            }
            if let Some(p) = &rr.capture_path {
                println!("raw capture: {p}");
            }
            if !rr.spec_failures.is_empty() {
                println!("OUT OF SPEC ([spec]): {}", rr.spec_failures.join(", "));
            }
        }
        status => {
            println!("run {}: {status}{}", rr.run, rr.reason.as_deref().map(|r| format!(": {r}")).unwrap_or_default());
            match &rr.capture_path {
                // A run that failed before its first byte has nothing to replay.
                Some(p) if std::fs::metadata(p).is_ok_and(|m| m.len() > 0) => println!("raw capture (replayable): {p}"),
                Some(p) => println!("raw capture: {p} (empty: nothing was received)"),
                None => {}
            }
        }
    }
    Ok(ExitCode::from(exit::of_run(&rr)))
}

/// Enter confirms the waiting prompt.
fn spawn_stdin_confirm(hub: Arc<Hub>) {
    let _ = std::thread::Builder::new().name("stdin".into()).spawn(move || {
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            if let Err(e) = hub.confirm() {
                eprintln!("{e}");
            }
            line.clear();
        }
    });
}

/// The live view: the progress bar (redrawn in place on a terminal, a
/// plain line every few seconds elsewhere), the prompts, warnings.
async fn print_events(hub: Arc<Hub>, tty: bool) {
    let mut rx = hub.subscribe();
    let mut sigma = String::new();
    let bar = super::progress::StatusBar::stdout();
    let mut plain = super::progress::PlainLines::every(std::time::Duration::from_secs(5));
    loop {
        let msg = match rx.recv().await {
            Ok(m) => m,
            Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
            Err(_) => return,
        };
        match msg {
            Message::Progress(p) => {
                if tty && bar.is_drawn() {
                    let detail = if sigma.is_empty() { String::new() } else { format!("1-sigma {sigma}") };
                    bar.set(p.fraction, &progress_line(&p, ""), &detail);
                } else if plain.due(&format!("{} {}", p.step, p.activity)) {
                    println!("{}", progress_line(&p, &sigma));
                }
            }
            Message::Estimate(e) => sigma = sigma_summary(&e.estimate),
            Message::Prompt(p) => {
                bar.println(&format!(">>> {}{}", p.text, if p.confirm { "  [Enter]" } else { "" }));
            }
            Message::Error(e) | Message::Warning(e) => bar.println(&format!("!!! {}", e.message)),
            Message::Result(_) => bar.clear(),
            Message::Status(_) | Message::Version(_) => {}
        }
        let _ = std::io::stdout().flush();
    }
}

pub fn progress_line(p: &Progress, sigma: &str) -> String {
    let step = if p.step_name == "alignment" || p.steps == 0 {
        "align".to_string()
    } else {
        format!("{}/{}", (p.step + 1).min(p.steps), p.steps)
    };
    format!(
        "step {step} {:>3.0}% | {} left | {} | lost {}{}",
        p.fraction * 100.0,
        super::progress::minutes_seconds(p.remaining_s),
        p.activity,
        p.lost_samples,
        if sigma.is_empty() { String::new() } else { format!(" | 1-sigma {sigma}") }
    )
}

/// The largest 1-sigma of each parameter group, for the progress line.
pub fn sigma_summary(r: &CalibrationResult) -> String {
    let max = |v: &[f64]| v.iter().cloned().fold(0.0_f64, f64::max);
    match &r.gyro {
        Some(g) => format!(
            "bias {:.4} deg/h, sf {:.1} ppm, mis {:.1} arcsec",
            max(&g.bias_sigma_deg_h),
            max(&g.scale_factor_sigma_ppm),
            max(&g.misalignment_sigma_arcsec.to_array())
        ),
        None => String::new(),
    }
}

/// The result table of `station run`, `station replay` and `station
/// results show`: every parameter with its 1-sigma in the paper's units; a
/// parameter the path left unobservable says so instead of a number.
pub fn result_table(r: &CalibrationResult) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{} {}", r.imu.model, r.imu.serial_number);
    let axes = ["x", "y", "z"];
    let triad = |s: &mut String, what: &str, unit: &str, v: &[f64; 3], sd: &[f64; 3], fmt: CellFormat| {
        for (i, ax) in axes.iter().enumerate() {
            row(s, &format!("{what} {ax} ({unit})"), v[i], sd[i], fmt);
        }
    };
    if let Some(g) = &r.gyro {
        let _ = writeln!(s, "  {:<28} {:>12} {:>12}", "gyro", "estimate", "1-sigma");
        triad(&mut s, "bias", "deg/h", &g.bias_deg_h, &g.bias_sigma_deg_h, CellFormat::Fixed(5));
        triad(&mut s, "scale factor", "ppm", &g.scale_factor_ppm, &g.scale_factor_sigma_ppm, CellFormat::Fixed(3));
        let (m, ms) = (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array());
        for (i, k) in crate::result::Misalignment::KEYS.iter().enumerate() {
            row(&mut s, &format!("misalignment {k} (arcsec)"), m[i], ms[i], CellFormat::Fixed(3));
        }
    }
    if let Some(a) = &r.accel {
        triad(&mut s, "accel bias", "m/s^2", &a.bias_m_s2, &a.bias_sigma_m_s2, CellFormat::Exp(3));
    }
    if let Some(a) = &r.accel_stage1 {
        triad(&mut s, "accel bias", "m/s^2", &a.bias_m_s2, &a.bias_sigma_m_s2, CellFormat::Exp(3));
        triad(
            &mut s,
            "accel scale factor",
            "ppm",
            &a.scale_factor_ppm,
            &a.scale_factor_sigma_ppm,
            CellFormat::Fixed(3),
        );
    }
    s
}

/// Each estimated parameter beside the simulated unit's true value, with
/// its error in reported sigmas, and the worst of them in one line.
pub fn truth_table(r: &CalibrationResult, truth: &CalibrationResult) -> String {
    use crate::report::params::parameters;
    let truths: std::collections::BTreeMap<String, f64> = parameters(truth).iter().map(|p| (p.id(), p.value)).collect();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "  {:<28} {:>12} {:>12} {:>12}",
        "against the simulated truth", "true value", "error", "error/sigma"
    );
    let (mut worst, mut n) = (0.0f64, 0);
    for p in parameters(r) {
        let Some(&t) = truths.get(&p.id()) else { continue };
        if !(p.value.is_finite() && p.sigma > 0.0) {
            let _ = writeln!(s, "  {:<28} {:>12}", format!("{} ({})", p.symbol(), p.unit), "unobservable");
            continue;
        }
        let (err, z) = (p.value - t, (p.value - t) / p.sigma);
        worst = worst.max(z.abs());
        n += 1;
        let _ = writeln!(
            s,
            "  {:<28} {:>12} {:>12} {:>12.2}",
            format!("{} ({})", p.symbol(), p.unit),
            format!("{t:.6}").trim_end_matches('0').trim_end_matches('.'),
            format!("{err:+.3e}"),
            z
        );
    }
    if n > 0 {
        let _ = writeln!(s, "all {n} within {:.1} sigma of the simulated truth", worst);
    }
    s
}

#[derive(Clone, Copy)]
enum CellFormat {
    Fixed(usize),
    Exp(usize),
}

/// One parameter: label, estimate, 1-sigma (NaN: unobservable, per the result file's null).
fn row(s: &mut String, label: &str, value: f64, sigma: f64, fmt: CellFormat) {
    let cell = |v: f64| match fmt {
        _ if !v.is_finite() => String::new(),
        CellFormat::Fixed(p) => format!("{v:.p$}"),
        CellFormat::Exp(p) => format!("{v:.p$e}"),
    };
    if value.is_finite() {
        let _ = writeln!(s, "  {label:<28} {:>12} {:>12}", cell(value), cell(sigma));
    } else {
        let _ = writeln!(s, "  {label:<28} {:>12}", "unobservable");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_truth_table_gives_each_error_in_sigmas_and_the_worst() {
        let unit = UnitIdent { model: "M".into(), serial_number: "S".into() };
        let mut truth = CalibrationResult::new(unit.clone());
        truth.gyro = Some(crate::result::GyroResult { bias_deg_h: [0.1, 0.2, 0.3], ..Default::default() });
        let mut r = CalibrationResult::new(unit);
        r.gyro = Some(crate::result::GyroResult {
            bias_deg_h: [0.11, 0.17, 0.3],
            bias_sigma_deg_h: [0.01, 0.01, 0.01],
            scale_factor_sigma_ppm: [1.0; 3],
            misalignment_sigma_arcsec: crate::result::Misalignment {
                xy: 1.0,
                xz: 1.0,
                yx: 1.0,
                yz: 1.0,
                zx: 1.0,
                zy: 1.0,
            },
            ..Default::default()
        });
        let t = truth_table(&r, &truth);
        assert!(t.contains("eps_y (deg/h)") && t.contains("-3.00"), "{t}");
        assert!(t.lines().any(|l| l.starts_with("all 12 within 3.0 sigma")), "{t}");
    }
    use crate::result::GyroResult;

    #[test]
    fn the_result_table_says_unobservable_instead_of_a_number() {
        let mut r = CalibrationResult::new(UnitIdent { model: "RLG-IMU".into(), serial_number: "SN1".into() });
        let mut g =
            GyroResult { bias_deg_h: [0.05, 0.05, 0.05], bias_sigma_deg_h: [0.005; 3], ..GyroResult::default() };
        g.scale_factor_ppm = [100.0, f64::NAN, 100.0];
        g.scale_factor_sigma_ppm = [0.13, f64::NAN, 0.13];
        r.gyro = Some(g);
        let t = result_table(&r);
        assert!(t.contains("  bias x (deg/h)                    0.05000      0.00500\n"), "{t}");
        assert!(t.contains(&format!("  {:<28} {:>12}\n", "scale factor y (ppm)", "unobservable")), "{t}");
        assert!(!t.contains("NaN"), "{t}");
    }
}
