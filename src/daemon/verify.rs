//! `station run --stage verify` (docs/verify.md, "On the station"): the
//! unit stays still on its mount for `verify.duration_s` while the station
//! records it, exactly as the other stages record their raw capture; then
//! the newest stored stage-2 compensation of the unit (with the stage-1
//! record under it) is applied to that capture and `src/verify` navigates
//! it, with and without the compensation. The verification is stored in
//! the run's result (`run.verification`, [`RunVerification`]).

use std::path::Path;
use std::sync::atomic::AtomicU64;
use std::sync::Arc;

use tokio::sync::{mpsc, watch};

use crate::config::Config;
use crate::engine::frontend::{FrontEnd, NavIncrement};
use crate::export::Compensation;
use crate::noise::dwell::RunNoise;
use crate::path::executor::ImuState;
use crate::path::{PathConfig, Step};
use crate::result::CalibrationResult;
use crate::store::RunStore;
use crate::verify::station::{RunVerification, VerifiedCalibration, RUN_VERIFY_SCHEMA};

use super::engine_thread::{feed, LiveSide};
use super::source::ToEngine;

/// What a verify run verifies: the unit's newest stored stage-2 result and
/// the compensation built from it.
pub struct Target {
    pub verified: VerifiedCalibration,
    pub comp: Compensation,
}

/// The unit's newest completed stage-2 run with a result, its compensation
/// (the stage-1 record it was computed on composed under it, as in the
/// navigation computer), or why there is none to verify.
pub fn newest_stage2(cfg: &Config, store: &dyn RunStore, serial: &str) -> Result<Target, String> {
    let runs = store.list().map_err(|e| e.to_string())?;
    // Newest first.
    for s in runs.iter().filter(|s| s.serial_number == serial && s.stage == crate::control::Stage::Gyro.name()) {
        if s.status != "completed" {
            continue;
        }
        let rec = store.get(s.id).map_err(|e| e.to_string())?;
        let Some(result) = rec.result.and_then(|v| serde_json::from_value::<CalibrationResult>(v).ok()) else {
            continue;
        };
        if result.gyro.is_none() {
            continue;
        }
        let applied = result.run.get("stage1_applied").filter(|v| v.is_object()).cloned();
        let mut with_stage1 = result.clone();
        if let Some(a) = &applied {
            with_stage1.accel_stage1 = Some(stage1_under(cfg, store, serial, s.id, a)?);
        }
        let comp = Compensation::from_result(&with_stage1).map_err(|e| {
            format!(
                "the newest stage-2 result of '{}' (run {}) gives no compensation to verify ({e}); \
                 calibrate the unit again with `station run`",
                crate::cli::printable(serial),
                s.id
            )
        })?;
        return Ok(Target {
            verified: VerifiedCalibration {
                run: s.id,
                station: s.station.clone(),
                started: s.started.clone(),
                ended: s.ended.clone(),
                stage1: applied,
            },
            comp,
        });
    }
    Err(format!(
        "no stored stage-2 calibration of '{}' to verify in {}: run `station run` (stage 2) for this unit first, \
         then `station run --stage verify`",
        crate::cli::printable(serial),
        store.describe()
    ))
}

/// The stage-1 parameters a stage-2 result was computed on (its
/// `run.stage1_applied` names the record): the station's files, else the store.
fn stage1_under(
    cfg: &Config,
    store: &dyn RunStore,
    serial: &str,
    run: i64,
    applied: &serde_json::Value,
) -> Result<crate::result::AccelStage1Result, String> {
    let id = applied.get("id").and_then(|v| v.as_str()).unwrap_or_default();
    if let Ok(records) = crate::stage1::store::list(&cfg.store.results_dir, serial) {
        if let Some(r) = records.iter().find(|r| r.id == id) {
            return Ok(r.params().clone());
        }
    }
    if let Ok(rows) = store.stage1_records(serial) {
        if let Some(row) = rows.iter().find(|r| r.id == id) {
            let rec = crate::stage1::store::from_row(row).map_err(|e| e.to_string())?;
            return Ok(rec.params().clone());
        }
    }
    Err(format!(
        "run {run} (the newest stage-2 calibration of '{}') was computed on stage-1 record '{}', which is neither \
         under {} nor in the store: its compensation cannot be rebuilt; restore that record or calibrate again",
        crate::cli::printable(serial),
        crate::cli::printable(id),
        crate::stage1::store::unit_dir(&cfg.store.results_dir, serial)
            .map(|d| d.display().to_string())
            .unwrap_or_default()
    ))
}

/// The path a verify run executes: the unit still for `verify.duration_s`
/// (the alignment, then the navigation), no table motion, no re-mounts.
pub fn static_path(cfg: &Config) -> PathConfig {
    let v = &cfg.verify;
    PathConfig {
        name: "verify: static".into(),
        align_s: v.align_s,
        steps: vec![Step {
            name: "still: free-inertial navigation".into(),
            inner_deg: None,
            outer_deg: None,
            up: None,
            inner_axis: None,
            mark_axis: None,
            settle_s: (v.duration_s - v.align_s).max(0.0),
            turns: Vec::new(),
        }],
    }
}

/// The config the executor runs for a verify run.
pub fn exec_config(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.path = static_path(cfg);
    c
}

/// The live side of a verify run: the engine's front-end over the samples,
/// for the stillness the executor's dwells wait for (no estimation live:
/// the verification is computed over the recorded capture at the end).
struct VerifySide {
    front: FrontEnd,
    out: Vec<NavIncrement>,
}

impl LiveSide for VerifySide {
    type Error = std::convert::Infallible;

    fn take(&mut self, batch: &[station_drivers::imu::Sample]) -> Result<bool, Self::Error> {
        for s in batch {
            self.front.push(s, &mut self.out);
            self.out.clear();
        }
        Ok(true)
    }

    fn is_still(&self) -> bool {
        self.front.is_still()
    }
}

/// A verify run's engine thread: [`VerifySide`] fed until the sample loop closes.
pub(super) fn verify_thread(
    cfg: &Config,
    rx: mpsc::Receiver<ToEngine>,
    state_tx: watch::Sender<ImuState>,
    processed: Arc<AtomicU64>,
) -> Result<(), crate::engine::frontend::FrontEndError> {
    let front = FrontEnd::new(&cfg.engine(), None)?;
    let mut side = VerifySide { front, out: Vec::new() };
    let Ok(()) = feed(&mut side, rx, &state_tx, &processed);
    Ok(())
}

/// The final pass of a verify run: over the recorded capture, the
/// navigation with the compensation and without it, and the noise.
pub fn verify_recorded(
    cfg: &Config,
    capture: &Path,
    target: &Target,
    alive: &dyn Fn(),
) -> Result<RunVerification, String> {
    let capture = crate::replay::Capture::open(capture, false).map_err(|e| e.to_string())?;
    let cfg = capture.config_for(cfg);
    let mut pass_samples = 0u64;
    let pass =
        |what: &str, f: &mut dyn FnMut(&mut dyn Iterator<Item = station_drivers::imu::Sample>)| -> Result<(), String> {
            let mut read_error = None;
            let mut n = 0u64;
            let mut samples = capture.samples(&cfg).map_err(|e| e.to_string())?.map_while(|s| match s {
                Ok(s) => {
                    n += 1;
                    if n.is_multiple_of(200_000) {
                        alive();
                    }
                    Some(s)
                }
                Err(e) => {
                    read_error = Some(e);
                    None
                }
            });
            f(&mut samples);
            drop(samples);
            match read_error {
                // A read error ends the stream: never a verification of part of it.
                Some(e) => Err(format!("{what}: reading {}: {e}", capture.path.display())),
                None => Ok(()),
            }
        };
    let mut with_comp = None;
    pass("verification with the compensation", &mut |s| {
        let mut counted = s.inspect(|_| pass_samples += 1);
        with_comp = Some(crate::verify::verify_samples(&cfg, Some(target.comp.clone()), &mut counted));
    })?;
    let recorded_s = pass_samples as f64 / cfg.imu.sample_rate_hz;
    let mut without_comp = None;
    pass("verification without the compensation", &mut |s| {
        without_comp = Some(crate::verify::verify_samples(&cfg, None, s));
    })?;
    let mut noise = None;
    pass("noise", &mut |s| noise = Some(RunNoise::measure(&cfg, s)))?;
    let fail = |what: &str, e: crate::verify::VerifyError| format!("the verification {what}: {e}");
    let with_comp = with_comp.expect("the pass ran").map_err(|e| fail("with the compensation", e))?;
    let without_comp = without_comp.expect("the pass ran").map_err(|e| fail("without the compensation", e))?;
    Ok(RunVerification {
        schema: RUN_VERIFY_SCHEMA.into(),
        verified: target.verified.clone(),
        recorded_s,
        with_comp,
        without_comp,
        noise: noise.expect("the pass ran"),
    })
}
