//! `station sim`: the simulated station: offline captures and mock devices.
//!
//! - `station sim --config FILE --out CAPTURE.bin [--truth TRUTH.json]` runs
//!   the configured path offline at full speed and writes a serial capture
//!   (docs/icd.md section 1 frames, plus its sidecar) and the true parameters.
//! - `station sim serve [--config FILE]` serves the mock IMU on a pty and the
//!   simulated rate table on loopback TCP and a pty, until Ctrl-C.
//!
//! "sim" in four places, one job each: `station_drivers::sim` is the
//! simulator (physics, the simulated IMU and table, their servers; it knows
//! nothing of `station.toml`); `station::simrun` maps the station's config
//! onto it (the offline run, the truth, the devices' `ServeConfig`);
//! `station::daemon::sim` starts its devices in-process for a run with
//! `interface.kind` or `table.kind = "sim"`; `station::cli::sim` is the
//! `station sim` command.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use station_drivers::imu::capture::{CaptureInterface, CaptureMeta, CaptureWriter, UnitInfo};
use station_drivers::imu::frame::encode_sample;
use station_drivers::sim::faults::FaultInjector;

use crate::cli::locate::load_config;
use crate::simrun::{serve_config, simulate};
use station_drivers::sim::SimServer;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<SimCommand>,
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Write the serial capture here (and its sidecar CAPTURE.bin.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the true parameters here, in the ICD result schema.
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Serve the mock IMU (pty) and the simulated rate table (TCP and pty).
    Serve(ServeArgs),
}

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Serve the table on this address instead of `table.address`.
    #[arg(long)]
    pub table_address: Option<String>,
    /// Also make a stable symlink to the IMU pty here (it survives a
    /// simulated disconnect, like a udev name).
    #[arg(long)]
    pub imu_link: Option<PathBuf>,
    /// Stop after this much IMU time, seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Some(SimCommand::Serve(a)) => serve(a),
        None => {
            let out = args.out.context("`station sim` needs --out CAPTURE.bin (or `station sim serve`)")?;
            offline(args.config, out, args.truth)
        }
    }
}

fn offline(config: Option<PathBuf>, out: PathBuf, truth_path: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    let cfg = load_config(config.as_deref())?;
    // The simulated unit is `[sim]`, whatever the store holds.
    let meta = CaptureMeta::new(
        UnitInfo { model: cfg.imu.model.clone(), serial_number: cfg.imu.serial_number.clone() },
        cfg.digest(),
        CaptureInterface::Sim { description: format!("station sim, seed {}, path '{}'", cfg.sim.seed, cfg.path.name) },
    );
    let mut writer = CaptureWriter::create(&out, meta)?;
    let mut faults = FaultInjector::new(&cfg.sim.faults, cfg.imu.sample_rate_hz, cfg.sim.seed);
    let mut buf = Vec::with_capacity(64 * 1024);
    let mut err = None;
    let started = std::time::Instant::now();
    // On a terminal: a bar over the path's IMU time.
    let bar = crate::cli::progress::StatusBar::stdout();
    let total_s = match bar.is_drawn() && cfg.check().is_empty() {
        true => crate::simrun::lay_out(&cfg).map_or(0.0, |l| l.3),
        false => 0.0,
    };
    let samples_per_update = (cfg.imu.sample_rate_hz as u64).max(1);
    let mut samples = 0u64;
    let run = simulate(&cfg, &mut |s| {
        samples += 1;
        if samples.is_multiple_of(samples_per_update) && bar.is_drawn() {
            let done_s = samples as f64 / cfg.imu.sample_rate_hz;
            let what = format!("simulating {} of {} s", done_s.round(), total_s.round());
            let (fraction, status) = crate::cli::progress::over_imu_time(&what, done_s, total_s, started);
            bar.set(fraction, &status, "");
        }
        faults.emit_frame(&encode_sample(s), &mut buf);
        if buf.len() >= 60 * 1024 {
            if err.is_none() {
                err = writer.write(&buf).err();
            }
            buf.clear();
        }
    })?;
    bar.clear();
    if let Some(e) = err {
        return Err(e.into());
    }
    writer.write(&buf)?;
    let mut injected = faults.counts;
    injected.dropped_samples = run.dropped_samples;
    writer.set_extra("sim_seed", serde_json::json!(cfg.sim.seed));
    writer.set_extra("path_name", serde_json::json!(cfg.path.name));
    writer.set_extra("samples_generated", serde_json::json!(run.samples));
    writer.set_extra("duration_s", serde_json::json!(run.duration_s));
    writer.set_extra("injected_faults", serde_json::to_value(injected)?);
    // Stage 1 replays need the table-reported attitude of each still dwell.
    writer.set_extra("dwells", serde_json::to_value(&run.dwells)?);
    writer.set_extra("steps", serde_json::to_value(&run.steps)?);
    let meta = writer.finish()?;
    if let Some(p) = &truth_path {
        std::fs::write(p, run.truth.to_json_pretty()).with_context(|| format!("cannot write truth {}", p.display()))?;
    }
    let wall = started.elapsed().as_secs_f64();
    println!(
        "wrote {} ({} bytes, {} samples, {:.1} s of IMU time in {:.1} s: {:.0}x real time)",
        out.display(),
        meta.bytes.unwrap_or(0),
        run.samples - run.dropped_samples,
        run.duration_s,
        wall,
        run.duration_s / wall.max(1e-9)
    );
    if injected != Default::default() {
        println!(
            "injected: {} dropped samples, {} corrupted frames, {} garbage bursts ({} bytes)",
            injected.dropped_samples, injected.corrupted_frames, injected.garbage_bursts, injected.garbage_bytes
        );
    }
    if let Some(p) = &truth_path {
        println!("truth: {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn serve(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let cfg = load_config(args.config.as_deref())?;
    let mut sc = serve_config(&cfg, args.table_address);
    sc.imu_link = args.imu_link;
    sc.duration_s = args.duration_s;
    let server = SimServer::start(sc)?;
    println!("imu: {}", server.imu_path().display());
    if server.imu_path() != server.imu_pty_path() {
        println!("imu pty: {}", server.imu_pty_path().display());
    }
    if let Some(a) = server.table_addr() {
        println!("table tcp: {a}");
    }
    if let Some(p) = server.table_pty_path() {
        println!("table pty: {}", p.display());
    }
    println!("serving at {}x real time, {} Hz; Ctrl-C to stop", cfg.sim.speedup, cfg.imu.sample_rate_hz);
    use std::io::Write as _;
    let _ = std::io::stdout().flush();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc_flag(flag)?;
    let mut last_print = std::time::Instant::now();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(100));
        if let Some(d) = args.duration_s {
            if server.stats().imu_time_us as f64 >= d * 1e6 {
                break;
            }
        }
        if last_print.elapsed().as_secs() >= 10 {
            last_print = std::time::Instant::now();
            let s = server.stats();
            tracing::info!(imu_time_s = s.imu_time_us as f64 * 1e-6, sent = s.sent_samples, "mock IMU serving");
        }
    }
    let s = server.stats();
    server.shutdown();
    println!("{}", serde_json::to_string(&s)?);
    Ok(ExitCode::SUCCESS)
}

/// SIGINT / SIGTERM set `flag` (no handler crate: a self-pipe is not needed
/// for a flag polled every 100 ms).
fn ctrlc_flag(flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> anyhow::Result<()> {
    static FLAG: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> = std::sync::OnceLock::new();
    let _ = FLAG.set(flag);
    extern "C" fn on_signal(_: libc::c_int) {
        if let Some(f) = FLAG.get() {
            f.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
    // SAFETY: installing an async-signal-safe handler (it only stores an atomic).
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    Ok(())
}
