//! The command-line side of stage 1 (`station run --stage accel`,
//! `station replay --stage accel`) and of stage 2's use of the stored
//! stage-1 parameters. CLI code: files, the run database, the clock, anyhow.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use station_drivers::imu::capture::{CaptureInterface, CaptureMeta, CaptureWriter, SerialCaptureReader, UnitInfo};
use station_drivers::imu::frame::encode_sample;
use station_drivers::imu::Sample;

use super::store::{self, Stage1Record};
use super::{Stage1Outcome, Stage1Position};
use crate::config::{Config, InterfaceKind, TableKind};
use crate::result::{CalibrationResult, Misalignment};
use crate::store::{NewRun, RunStatus, Store};

/// A stage-1 run's products.
#[derive(Debug)]
pub struct AccelRun {
    pub run_id: i64,
    pub capture: PathBuf,
    pub result: CalibrationResult,
    pub result_path: PathBuf,
    pub record: Stage1Record,
    pub outcome: Stage1Outcome,
}

/// The samples of a serial capture; a read error ends the stream and is
/// kept for the caller.
fn capture_samples(
    path: &Path,
) -> anyhow::Result<(impl Iterator<Item = Sample>, std::rc::Rc<std::cell::RefCell<Option<String>>>)> {
    let mut reader = SerialCaptureReader::open(path).with_context(|| format!("opening {}", path.display()))?;
    let err = std::rc::Rc::new(std::cell::RefCell::new(None));
    let e2 = err.clone();
    let it = std::iter::from_fn(move || match reader.next_sample() {
        Ok(s) => s,
        Err(e) => {
            *e2.borrow_mut() = Some(e.to_string());
            None
        }
    });
    Ok((it, err))
}

/// Stage 1 over a recording whose sidecar carries the table-reported
/// positions (`stage1_positions`): what `station replay --stage accel` does.
pub fn replay_accel(cfg: &Config, capture: &Path) -> anyhow::Result<(Stage1Outcome, CalibrationResult)> {
    let meta = CaptureMeta::load_for(capture)
        .with_context(|| format!("reading the sidecar of {}", capture.display()))?
        .with_context(|| {
            format!(
                "{} has no sidecar ({}): a stage-1 recording needs the table-reported positions it carries",
                capture.display(),
                station_drivers::imu::capture::sidecar_path(capture).display()
            )
        })?;
    let positions = super::positions_from_sidecar(&meta.extra)
        .with_context(|| format!("{}: not a stage-1 recording", capture.display()))?;
    let (samples, err) = capture_samples(capture)?;
    let outcome =
        super::run_replay(cfg, samples, positions).with_context(|| format!("stage 1 over {}", capture.display()));
    if let Some(e) = err.borrow().as_ref() {
        anyhow::bail!("reading {}: {e}", capture.display());
    }
    let outcome = outcome?;
    let mut result = outcome.to_result(cfg);
    result.imu.serial_number = meta.unit.serial_number.clone();
    result.imu.model = meta.unit.model.clone();
    result.run.insert("capture".into(), capture.display().to_string().into());
    for k in ["run", "simulated", "sim_seed"] {
        if let Some(v) = meta.extra.get(k) {
            result.run.insert(if k == "run" { "run_id".into() } else { k.into() }, v.clone());
        }
    }
    Ok((outcome, result))
}

/// `station run --stage accel`: the stage-1 path end to end, the
/// parameters stored for the unit. On the simulated station (interface and
/// table `sim`) the path runs offline at full speed on the simulated table
/// (rigid mount, gyros off, the unit's stage-1 errors present) and is
/// recorded like a live run: a raw capture whose sidecar carries the
/// table-reported positions, then stage 1 over that capture, so that
/// `station replay --stage accel` on it gives the same numbers.
pub fn run_accel(cfg: &Config, serial: &str, quiet: bool) -> anyhow::Result<AccelRun> {
    if cfg.interface.kind != InterfaceKind::Sim || cfg.table.kind != TableKind::Sim {
        anyhow::bail!(
            "stage 1 on a real rate table is not wired into `station run` in this build (only the simulated station: interface.kind = \"sim\", table.kind = \"sim\"); record the multi-position test with the table's attitudes in the sidecar key `{}` and use `station replay --stage accel`",
            super::SIDECAR_KEY
        );
    }
    store::unit_dir(&cfg.store.results_dir, serial)?;
    let mut ucfg = cfg.clone();
    ucfg.imu.serial_number = serial.to_string();
    let scfg = sim_stage1_config(&ucfg);
    let issues = scfg.check();
    if !issues.is_empty() {
        anyhow::bail!(
            "the stage-1 run's config is invalid:\n{}",
            issues.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n")
        );
    }
    let db = Store::open(&cfg.store.database)?;
    let run_id = db.begin(&NewRun {
        model: cfg.imu.model.clone(),
        serial_number: serial.to_string(),
        stage: "accel".into(),
        mode: "table".into(),
        config_toml: scfg.to_toml(),
        config_digest: scfg.digest(),
        capture_path: None,
    })?;
    let r = run_accel_inner(&scfg, &db, run_id, quiet);
    if let Err(e) = &r {
        let _ = db.finish(run_id, &RunStatus::Failed(format!("{e:#}")), None, None);
    }
    r
}

/// The config of a stage-1 run on the simulated station: the `[stage1]`
/// path, rigid mount, gyros off, and the simulated unit's stage-1
/// accelerometer errors present (stage 2 on the same unit has them too,
/// see [`store::sim_unit_for_stage2`]).
pub fn sim_stage1_config(cfg: &Config) -> Config {
    let mut c = super::sim_config(cfg);
    c.sim.accel.stage1_errors = true;
    c
}

fn run_accel_inner(scfg: &Config, db: &Store, run_id: i64, quiet: bool) -> anyhow::Result<AccelRun> {
    let serial = scfg.imu.serial_number.clone();
    std::fs::create_dir_all(&scfg.capture.dir)
        .with_context(|| format!("capture.dir {}", scfg.capture.dir.display()))?;
    let stamp: String = crate::store::now_rfc3339().chars().filter(|c| c.is_ascii_alphanumeric()).collect();
    let capture = scfg.capture.dir.join(format!("{serial}-run{run_id}-accel-{}.bin", &stamp[..15.min(stamp.len())]));
    db.set_capture(run_id, &capture)?;
    let (_, dwells, steps, _) = crate::simrun::lay_out(scfg)?;
    let positions = super::positions_from_dwells(&dwells);
    // A latched table fault (sim.faults.table_fault_on_move = N) stops the
    // table halfway through its N-th move: the run ends there.
    let fault = table_fault(scfg, &steps);
    let mut meta = CaptureMeta::new(
        UnitInfo { model: scfg.imu.model.clone(), serial_number: serial.clone() },
        scfg.digest(),
        CaptureInterface::Sim {
            description: format!("simulated station, stage 1 (rigid mount, gyros off), seed {}", scfg.sim.seed),
        },
    );
    meta.extra.insert("run".into(), run_id.into());
    meta.extra.insert("stage".into(), "accel".into());
    meta.extra.insert("path".into(), scfg.path.name.clone().into());
    meta.extra.insert("simulated".into(), true.into());
    meta.extra.insert("sim_seed".into(), scfg.sim.seed.into());
    let mut writer = CaptureWriter::create(&capture, meta)?;
    let mut buf = Vec::with_capacity(64 * 1024);
    let mut err = None;
    let stop_t_s = fault.as_ref().map(|f| f.1);
    let t_end_us = stop_t_s.map(|t| (t * 1e6) as u64);
    let mut t_us = 0u64;
    let mut last: Option<u32> = None;
    let sim = crate::simrun::simulate(scfg, &mut |s| {
        if let Some(l) = last {
            t_us += s.t_us.wrapping_sub(l) as u64;
        }
        last = Some(s.t_us);
        if t_end_us.is_some_and(|e| t_us > e) {
            return;
        }
        buf.extend_from_slice(&encode_sample(s));
        if buf.len() >= 60 * 1024 {
            if err.is_none() {
                err = writer.write(&buf).err();
            }
            buf.clear();
        }
    })?;
    if let Some(e) = err {
        return Err(e.into());
    }
    writer.write(&buf)?;
    let recorded: Vec<Stage1Position> = match stop_t_s {
        Some(t) => positions.iter().filter(|p| p.t_end_s <= t).cloned().collect(),
        None => positions.clone(),
    };
    writer.set_extra(super::SIDECAR_KEY, super::positions_to_sidecar(&recorded));
    writer.set_extra("table", format!("simulated table {}", scfg.sim.table.serial).into());
    writer.finish()?;
    if let Some((why, _)) = fault {
        anyhow::bail!("{why}; stage 1 stopped with {} of {} positions measured (the raw capture {} is kept); clear the table fault and run stage 1 again", recorded.len(), positions.len(), capture.display());
    }
    let (outcome, mut result) = replay_accel(scfg, &capture)?;
    result.run.insert("mode".into(), "table".into());
    result.run.insert("sim_samples".into(), sim.samples.into());
    let results_dir = &scfg.store.results_dir;
    std::fs::create_dir_all(results_dir).with_context(|| format!("store.results_dir {}", results_dir.display()))?;
    let record = store::save(results_dir, &result, &crate::store::now_rfc3339())?;
    result = record.result.clone();
    let result_path = results_dir.join(format!("{serial}-run{run_id}.json"));
    std::fs::write(&result_path, result.to_json_pretty())
        .with_context(|| format!("writing {}", result_path.display()))?;
    db.finish(run_id, &RunStatus::Completed, Some(&result.to_json_pretty()), Some(&result_path))?;
    if !quiet {
        print!("{}", outcome_text(&outcome));
    }
    Ok(AccelRun { run_id, capture, result, result_path, record, outcome })
}

/// Where the simulated table's latched fault ends the run: the reason and
/// the IMU time (the start of the step whose move faults).
fn table_fault(cfg: &Config, steps: &[station_drivers::sim::StepMark]) -> Option<(String, f64)> {
    let n = cfg.sim.faults.table_fault_on_move? as usize;
    let ops = crate::path::compile(&cfg.path, &cfg.table);
    let mut moves = 0;
    let mut step = None;
    for op in &ops {
        match op {
            crate::path::Op::StepStart { index, .. } => step = Some(*index),
            crate::path::Op::MoveTo { .. } | crate::path::Op::Turn { .. } => {
                moves += 1;
                if moves == n {
                    let i = step?;
                    let t = steps.iter().find(|s| s.index == i)?.t_s;
                    return Some((
                        format!(
                            "the rate table latched a fault (simulated: sim.faults.table_fault_on_move = {n}) moving to position P{:02}",
                            i + 1
                        ),
                        t,
                    ));
                }
            }
            _ => {}
        }
    }
    None
}

/// The parameters with 1-sigma and the per-position residuals.
#[allow(clippy::needless_range_loop)] // k indexes several parallel arrays
pub fn outcome_text(o: &Stage1Outcome) -> String {
    let mut s = String::new();
    let r = &o.result;
    let _ = writeln!(
        s,
        "stage 1: {} positions used, g = {:.6} m/s^2, table attitude error seen {:.2} arcsec",
        o.used, o.gravity_m_s2, o.table_sigma_arcsec
    );
    let _ = writeln!(s, "{:<22} {:>14} {:>12}  unit", "parameter", "estimate", "1-sigma");
    let ax = ["x", "y", "z"];
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3e} {:>12.2e}  m/s^2",
            format!("accel bias {}", ax[k]),
            r.bias_m_s2[k],
            r.bias_sigma_m_s2[k]
        );
    }
    for k in 0..3 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3} {:>12.3}  ppm",
            format!("accel sf {}", ax[k]),
            r.scale_factor_ppm[k],
            r.scale_factor_sigma_ppm[k]
        );
    }
    let (m, ms) = (r.misalignment_arcsec.to_array(), r.misalignment_sigma_arcsec.to_array());
    for k in 0..6 {
        let _ = writeln!(
            s,
            "{:<22} {:>14.3} {:>12.3}  arcsec",
            format!("accel mis {}", Misalignment::KEYS[k]),
            m[k],
            ms[k]
        );
    }
    let _ =
        writeln!(s, "{:<6} {:>11} {:>11} {:>11} {:>7}  residual (ug), |standardized|", "pos", "x", "y", "z", "z-max");
    let ug = 1e6 / 9.80665;
    for p in &o.positions {
        let res = p.residual_m_s2;
        let _ = writeln!(
            s,
            "{:<6} {:>11.2} {:>11.2} {:>11.2} {:>7.2}{}",
            p.label,
            res[0] * ug,
            res[1] * ug,
            res[2] * ug,
            p.standardized_residual,
            if p.used {
                String::new()
            } else {
                format!("  not used ({}); re-measured", p.reason.as_deref().unwrap_or("bad"))
            }
        );
    }
    s
}

/// For stage 2 (`station run`, `station replay`): the stage-1 record to
/// apply to `serial`, the newest stored one. An unreadable store is an error
/// (never silently none).
pub fn stage1_for(cfg: &Config, serial: &str) -> anyhow::Result<Option<Stage1Record>> {
    store::for_stage2(cfg, serial).map_err(Into::into)
}

/// The line stage 2 prints about it.
pub fn applied_line(r: Option<&Stage1Record>) -> String {
    match r {
        Some(r) => format!("stage-1 compensation applied: {}", r.describe()),
        None => "stage-1 compensation: none stored for this unit (run `station run --stage accel` first)".into(),
    }
}

/// Which stage a `station run` or `station replay` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum StageArg {
    /// Stage 2: gyros (and the accelerometer turn-on bias), absorbers fitted.
    #[default]
    Gyro,
    /// Stage 1: accelerometers on the precise table, rigid mount, gyros off.
    Accel,
}

/// `station replay --stage accel CAPTURE --config C --out R`.
pub fn replay_cmd(cfg: &Config, capture: &Path, out: &Path, quiet: bool) -> anyhow::Result<std::process::ExitCode> {
    let (outcome, result) = replay_accel(cfg, capture)?;
    std::fs::write(out, result.to_json_pretty()).with_context(|| format!("writing {}", out.display()))?;
    if !quiet {
        print!("{}", outcome_text(&outcome));
        println!("result written to {}", out.display());
        println!("(not stored for stage 2: `station run --stage accel` stores what it measures)");
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// `station run --stage accel [--serial SN]`.
pub fn run_cmd(cfg: &Config, serial: Option<&str>) -> anyhow::Result<std::process::ExitCode> {
    let serial = serial.unwrap_or(&cfg.imu.serial_number);
    let run = run_accel(cfg, serial, false)?;
    println!("run {}: completed", run.run_id);
    println!("stage-1 parameters stored for {serial}: {}", run.record.describe());
    println!("result file: {}", run.result_path.display());
    println!("raw capture: {}", run.capture.display());
    Ok(std::process::ExitCode::SUCCESS)
}

/// The same line from a stage-2 result's `run.stage1_applied`.
pub fn applied_line_of(r: &CalibrationResult) -> String {
    match r.run.get("stage1_applied") {
        Some(a @ serde_json::Value::Object(_)) => format!(
            "stage-1 compensation applied: stage-1 record {} of {} ({})",
            a["id"].as_str().unwrap_or("?"),
            a["date"].as_str().unwrap_or("?"),
            a["path"].as_str().unwrap_or("?")
        ),
        _ => applied_line(None),
    }
}
