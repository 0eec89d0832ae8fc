//! One run's life, from its row in the store to its stored outcome, as a
//! [`Run`] with its phases in order: [`Run::begin`] (the unit, the row),
//! [`Run::preflight`] (stage 1's table, the verification's target, the
//! stage-1 record, storage: refused before anything starts),
//! [`Run::record`] (the simulated devices, the raw capture, the table),
//! [`Run::drive`] (the source, the sample loop, the engine thread, the
//! executor over the path), [`Run::final_pass`] (the same computation as
//! `station replay` over the capture) and [`Run::store`] (the run's row,
//! what the hub is told).

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

use station_drivers::imu::can::CanSource;
use station_drivers::imu::capture::{CaptureInterface, CaptureMeta, CaptureWriter, UnitInfo};
use station_drivers::imu::serial::{FirstOpen, SerialSource, SourceBuilder, SourceEvent, SourceStats};
use station_drivers::imu::Sample;
use station_drivers::table::{Acutrol, ClientOptions, LineTransport, StreamLink, TableClient};

use crate::config::{Config, InterfaceKind, TableKind};
use crate::control::{Hub, Message, RunMode, RunResult, Stage, State};
use crate::path::executor::{ExecError, ExecReport, Executor, ImuState, OperatorHands, Stage1Live, Stage1Shared};
use crate::result::CalibrationResult;
use crate::stage1::store::Stage1Record;
use crate::store::{NewRun, RunStatus};

use super::engine_thread::{engine_thread, stage1_thread, LiveError};
use super::source::{sample_loop, ToEngine, BATCH, ENGINE_QUEUE};
use super::{default_mode, preflight, sim, verify, JobSpec, Station};

/// Who made the run: the station (`[station] name`, else the host name)
/// and, when given, the operator, in the result's `run` map.
fn record_who(cfg: &Config, spec: &JobSpec, result: &mut CalibrationResult) {
    result.run.insert("station".into(), cfg.station.resolved_name().into());
    if let Some(op) = &spec.operator {
        result.run.insert("operator".into(), op.clone().into());
    }
}

impl Station {
    /// One whole run. Never panics on device or data trouble: the outcome
    /// (completed, failed with the reason, aborted, interrupted) is stored
    /// and returned.
    pub async fn run_job(&self, spec: JobSpec, abort: CancellationToken, shutdown: CancellationToken) -> RunResult {
        let mut run = match Run::begin(self, &spec) {
            Ok(run) => run,
            Err(refused) => return *refused,
        };
        // The run stops on an abort or a shutdown, whichever comes first.
        let link = {
            let (c, a, s) = (run.cancel.clone(), abort.clone(), shutdown.clone());
            tokio::spawn(async move {
                tokio::select! { _ = a.cancelled() => {}, _ = s.cancelled() => {}, _ = c.cancelled() => {} }
                c.cancel();
            })
        };
        let outcome = run.phases().await;
        run.cancel.cancel();
        let _ = link.await;
        run.store(outcome, &shutdown).await
    }
}

/// What a run that completed gives: its result, and its result file (or
/// why that could not be written: the result is then kept in the store).
type Completed = (CalibrationResult, Result<PathBuf, String>);

/// One run, from its row in the store to its stored outcome.
struct Run<'a> {
    station: &'a Station,
    spec: &'a JobSpec,
    mode: RunMode,
    id: i64,
    /// An abort or a shutdown, whichever comes first.
    cancel: CancellationToken,
    /// The raw capture, from the moment it exists: kept (its digest
    /// stored) whatever the run's outcome.
    capture_path: Option<PathBuf>,
}

/// What the preflight found: which stage the run is, what it needs from
/// the store, and the configs its devices and its executor run.
struct Plan {
    accel: bool,
    /// A verification: the stage-2 result it verifies.
    target: Option<verify::Target>,
    /// Stage 2: the unit's newest stored stage-1 record, applied.
    stage1: Option<Stage1Record>,
    sim_cfg: Config,
    exec_cfg: Config,
}

/// What the run records with: the simulated devices (when configured), the
/// IMU device, the table.
struct Rig {
    sim: Option<sim::SimDevices>,
    device: PathBuf,
    table: Option<TableClient>,
}

/// The raw capture being written, and where.
struct Recording {
    writer: Arc<Mutex<CaptureWriter>>,
    path: PathBuf,
}

impl<'a> Run<'a> {
    /// The run's row in the store (and the hub told it is starting); a
    /// refusal is the run's result at once.
    fn begin(station: &'a Station, spec: &'a JobSpec) -> Result<Self, Box<RunResult>> {
        let cfg = &station.cfg;
        let refused = |reason: String| {
            Box::new(RunResult {
                run: 0,
                status: "failed".into(),
                reason: Some(reason),
                result_path: None,
                capture_path: None,
                spec_failures: Vec::new(),
                result: None,
            })
        };
        // Before anything is created: the unit's names name files.
        if let Err(e) = spec.unit.check() {
            return Err(refused(format!("unit: {e}; fix imu.serial_number / imu.model or --serial")));
        }
        let mode = spec.mode.unwrap_or_else(|| match spec.stage {
            Stage::Accel => default_mode(&crate::stage1::run_config(cfg)),
            Stage::Gyro => default_mode(cfg),
            Stage::Verify => default_mode(&verify::exec_config(cfg)),
        });
        let new = NewRun {
            model: spec.unit.model.clone(),
            serial_number: spec.unit.serial_number.clone(),
            stage: spec.stage.name().into(),
            mode: mode.name().into(),
            config_toml: cfg.to_toml(),
            config_digest: cfg.digest(),
            capture_path: None,
            operator: spec.operator.clone(),
        };
        let run_id = station.store(|s| s.begin(&new)).map_err(refused)?;
        station.hub.update_status(|s| {
            s.state = State::Starting;
            s.run = Some(run_id);
            s.serial_number = Some(spec.unit.serial_number.clone());
            s.stage = Some(spec.stage);
            s.mode = Some(mode);
            s.progress = None;
            s.prompt = None;
        });
        station.notifier.status(&format!("run {run_id}: starting"));
        Ok(Self { station, spec, mode, id: run_id, cancel: CancellationToken::new(), capture_path: None })
    }

    /// The phases between the row's start and its end.
    async fn phases(&mut self) -> Result<Completed, RunError> {
        let plan = self.preflight()?;
        let (mut rig, recording) = self.record(&plan).await?;
        let capture_path = recording.path.clone();
        let report = self.drive(&plan, &mut rig, recording).await?;
        // The table stays connected until the run ends (`rig` lives to here).
        let table = rig.table.as_ref().map(|t| t.ident().to_string());
        self.final_pass(plan, table, &capture_path, report).await
    }

    /// Everything that can be known to fail before anything starts.
    fn preflight(&self) -> Result<Plan, RunError> {
        let (cfg, spec) = (&self.station.cfg, self.spec);
        let accel = spec.stage == Stage::Accel;
        if accel {
            stage1_preflight(cfg, &spec.unit.serial_number)?;
        }
        // A verification needs the stage-2 result it verifies: refused before anything starts.
        let target = if spec.stage == Stage::Verify {
            let store = self.station.store.lock().unwrap_or_else(|e| e.into_inner());
            let t =
                verify::newest_stage2(cfg, &**store, &spec.unit.serial_number).map_err(RunError::NothingToVerify)?;
            tracing::info!(run = t.verified.run, "verifying the stage-2 compensation of run {}", t.verified.run);
            Some(t)
        } else {
            None
        };
        // Stage 2 applies the unit's newest stored stage-1 parameters. Stage 1
        // runs the `[stage1]` positions; the simulated unit is bolted rigidly
        // to the table with its gyros off (the offline stage-1 simulation's
        // unit). Its `[sim.accel]` errors are the same in both stages.
        let stage1 = if accel || target.is_some() {
            // A verification applies the stage-1 record under its stage-2 result (`verify::Target`).
            None
        } else {
            let store = self.station.store.lock().unwrap_or_else(|e| e.into_inner());
            crate::stage1::store::for_stage2_from(cfg, &**store, &spec.unit.serial_number)?
        };
        let sim_cfg = if accel {
            let mut c = cfg.clone();
            c.imu.serial_number = spec.unit.serial_number.clone();
            crate::stage1::sim_stage1_config(&c)
        } else {
            cfg.clone()
        };
        let exec_cfg = if accel {
            crate::stage1::run_config(cfg)
        } else if target.is_some() {
            verify::exec_config(cfg)
        } else {
            cfg.clone()
        };
        // Nothing starts, nothing moves, unless the run can keep its data.
        preflight::check_storage(&exec_cfg).map_err(RunError::Storage)?;
        Ok(Plan { accel, target, stage1, sim_cfg, exec_cfg })
    }

    /// The simulated devices (when the config asks for them), the raw
    /// capture (created before the first byte arrives), the table.
    async fn record(&mut self, plan: &Plan) -> Result<(Rig, Recording), RunError> {
        let (cfg, spec, run_id) = (&self.station.cfg, self.spec, self.id);
        let sim = if cfg.interface.kind == InterfaceKind::Sim || cfg.table.kind == TableKind::Sim {
            Some(sim::SimDevices::start(&plan.sim_cfg, &self.cancel).await.map_err(RunError::Simulator)?)
        } else {
            None
        };
        let device = match (&sim, cfg.interface.kind) {
            (Some(s), InterfaceKind::Sim) => s.imu_device(),
            (_, InterfaceKind::Serial) => cfg.interface.serial.device.clone(),
            (_, InterfaceKind::Can) => PathBuf::from(&cfg.interface.can.interface),
            (None, InterfaceKind::Sim) => unreachable!("the simulator starts for interface.kind = sim"),
        };

        // The raw capture, created before the first byte arrives.
        std::fs::create_dir_all(&cfg.capture.dir)
            .map_err(|source| RunError::CaptureDir { dir: cfg.capture.dir.clone(), source })?;
        let stamp = crate::store::now_rfc3339().replace([':', '-'], "").replace('.', "_");
        // A CAN capture is a candump log (docs/icd.md section 3).
        let can = cfg.interface.kind == InterfaceKind::Can;
        let capture_path = cfg.capture.dir.join(format!(
            "{}-run{run_id}-{}.{}",
            spec.unit.serial_number,
            &stamp[..15],
            if can { "log" } else { "bin" }
        ));
        let interface = match cfg.interface.kind {
            InterfaceKind::Sim => {
                CaptureInterface::Sim { description: format!("simulated IMU on {}", device.display()) }
            }
            InterfaceKind::Can => CaptureInterface::Can {
                interface: cfg.interface.can.interface.clone(),
                id_base: cfg.interface.can.id_base,
            },
            InterfaceKind::Serial => {
                CaptureInterface::Serial { device: device.display().to_string(), baud: cfg.interface.serial.baud }
            }
        };
        let unit = UnitInfo { model: spec.unit.model.clone(), serial_number: spec.unit.serial_number.clone() };
        let mut meta = CaptureMeta::new(unit, cfg.digest(), interface);
        meta.extra.insert("run".into(), run_id.into());
        meta.extra.insert("path".into(), plan.exec_cfg.path.name.clone().into());
        meta.extra.insert("stage".into(), spec.stage.name().into());
        if let Some(t) = &plan.target {
            meta.extra.insert("verifies_run".into(), t.verified.run.into());
        }
        if cfg.interface.kind == InterfaceKind::Sim {
            meta.extra.insert("simulated".into(), true.into());
            meta.extra.insert("sim_seed".into(), plan.sim_cfg.sim.seed.into());
        }
        let writer = CaptureWriter::create(&capture_path, meta)?;
        let capture = Arc::new(Mutex::new(writer));
        self.capture_path = Some(capture_path.clone());
        self.station.store.lock().unwrap_or_else(|e| e.into_inner()).set_capture(run_id, &capture_path)?;

        // The table.
        let table = match cfg.table.kind {
            TableKind::None => None,
            kind => {
                let reply = Duration::from_secs(2);
                let link: Box<dyn LineTransport> = match (kind, &sim) {
                    (TableKind::Sim, Some(s)) => Box::new(StreamLink::tcp(&s.table_address(), reply).await?),
                    (TableKind::Serial, _) => {
                        Box::new(StreamLink::serial(&cfg.table.device.to_string_lossy(), 9600, reply)?)
                    }
                    _ => Box::new(StreamLink::tcp(&cfg.table.address, reply).await?),
                };
                let opts = ClientOptions {
                    rate_limit_deg_s: cfg.table.rate_limit_deg_s,
                    accel_limit_deg_s2: cfg.table.accel_limit_deg_s2,
                    move_timeout_margin_s: cfg.table.move_timeout_margin_s,
                    poll_interval: Duration::from_millis(5),
                };
                Some(TableClient::connect(link, Box::new(Acutrol), opts).await?)
            }
        };
        if let Some(t) = &table {
            capture.lock().unwrap_or_else(|e| e.into_inner()).set_extra("table", t.ident().into());
        }
        Ok((Rig { sim, device, table }, Recording { writer: capture, path: capture_path }))
    }

    /// The path, driven: the IMU source teeing to the capture, the sample
    /// loop, the engine on its thread, the executor over the table or the
    /// operator; then everything stopped and the capture closed (also when
    /// the path failed). The simulated devices stop here.
    async fn drive(&self, plan: &Plan, rig: &mut Rig, recording: Recording) -> Result<ExecReport, RunError> {
        let (station, cfg, run_id, cancel) = (self.station, &self.station.cfg, self.id, &self.cancel);
        let Recording { writer: capture, path: capture_path } = recording;
        let can = cfg.interface.kind == InterfaceKind::Can;
        // The IMU source and the sample loop.
        let source_cancel = CancellationToken::new();
        let (sample_tx, sample_rx) = mpsc::channel::<Sample>(16 * BATCH);
        let source_queue = sample_tx.downgrade();
        let (event_tx, event_rx) = mpsc::channel::<SourceEvent>(64);
        let (fail_tx, mut fail_rx) = tokio::sync::oneshot::channel::<String>();
        let source_task = {
            let c = source_cancel.clone();
            let sink = Box::new(capture.clone());
            let run = if can {
                let source =
                    CanSource::new(&cfg.interface.can.interface, cfg.interface.can.id_base, cfg.imu.sample_rate_hz)
                        .with_raw_sink(sink)
                        .with_first_open(FirstOpen::FailFast);
                Box::pin(async move { source.run(sample_tx, event_tx, c).await.map_err(|e| e.to_string()) })
                    as std::pin::Pin<Box<dyn std::future::Future<Output = Result<SourceStats, String>> + Send>>
            } else {
                let source = SerialSource::new(&rig.device, cfg.interface.serial.baud)
                    .with_raw_sink(sink)
                    .with_first_open(FirstOpen::FailFast);
                Box::pin(async move { source.run(sample_tx, event_tx, c).await.map_err(|e| e.to_string()) })
            };
            tokio::spawn(async move {
                let r = run.await;
                if let Err(e) = &r {
                    let _ = fail_tx.send(e.clone());
                }
                r
            })
        };
        let (state_tx, state_rx) = watch::channel(ImuState { connected: true, ..Default::default() });
        let (engine_tx, engine_rx) = mpsc::channel::<ToEngine>(ENGINE_QUEUE);
        let processed = Arc::new(AtomicU64::new(0));
        // Samples the source has handed over (read by the sample loop, or
        // queued for it): how far the data has got, for the executor.
        let received = Arc::new(AtomicU64::new(0));
        let in_flight = crate::path::executor::InFlight::new(received.clone(), source_queue);
        let s1_live: Option<Stage1Shared> = plan.accel.then(|| Arc::new(Mutex::new(Stage1Live::default())));
        let engine = {
            let cfg = cfg.clone();
            let hub = station.hub.clone();
            let processed = processed.clone();
            let s1 = plan.stage1.as_ref().map(|r| r.params().clone());
            let live = s1_live.clone();
            let verifying = plan.target.is_some();
            std::thread::Builder::new()
                .name("engine".into())
                .spawn(move || match live {
                    Some(shared) => {
                        stage1_thread(&cfg, engine_rx, state_tx, processed, shared).map_err(LiveError::from)
                    }
                    None if verifying => {
                        verify::verify_thread(&cfg, engine_rx, state_tx, processed).map_err(LiveError::from)
                    }
                    None => engine_thread(&cfg, s1.as_ref(), engine_rx, state_tx, hub, run_id, processed)
                        .map(|_| ())
                        .map_err(LiveError::from),
                })
                .map_err(RunError::EngineThread)?
        };
        let sample_loop = tokio::spawn(sample_loop(
            sample_rx,
            event_rx,
            engine_tx,
            capture.clone(),
            Duration::from_secs_f64(cfg.capture.flush_interval_s),
            station.notifier.clone(),
            station.hub.clone(),
            processed,
            received.clone(),
        ));

        station.hub.update_status(|s| s.state = State::Running);
        station.notifier.status(&format!("run {run_id}: running"));
        let hands: Option<&dyn OperatorHands> = rig.sim.as_ref().and_then(|s| s.hands());
        let auto_confirm = station.auto_confirm || cfg.control.auto_confirm.unwrap_or(hands.is_some());
        let auto = auto_confirm.then(|| spawn_auto_confirm(station.hub.clone(), cancel.clone()));
        let mut exec = Executor::new(
            &plan.exec_cfg,
            self.mode,
            run_id,
            rig.table.as_mut(),
            state_rx.clone(),
            station.hub.clone(),
            cancel.clone(),
            hands,
        )
        .with_in_flight(in_flight);
        if let Some(shared) = &s1_live {
            exec = exec.with_stage1(shared.clone());
        }
        if plan.target.is_some() {
            // The only instruction a verification has (table or not: nothing moves).
            let text = format!(
                "verification: leave the unit still on its mount for {:.0} min ({:.0} s of alignment, then free-inertial navigation)",
                cfg.verify.duration_s / 60.0,
                cfg.verify.align_s
            );
            tracing::info!("{text}");
            station.hub.publish(Message::Prompt(crate::control::Prompt {
                run: run_id,
                id: station.hub.next_prompt_id(),
                step: 0,
                text,
                confirm: false,
                up: None,
                turn_deg: None,
                rate_deg_s: None,
            }));
        }
        // A source that fails to open ends the run at once, not after a timeout.
        let exec_result = tokio::select! {
            r = exec.run() => r,
            Ok(why) = &mut fail_rx => Err(ExecError::Imu(format!("the IMU source stopped: {why}"))),
        };
        if let Some(a) = auto {
            a.abort();
        }
        if let (Err(_), Some(t)) = (&exec_result, rig.table.as_mut()) {
            t.safe_stop().await;
        }

        // Stop the source; the sample loop drains and the engine finishes.
        source_cancel.cancel();
        let source_result = source_task.await;
        let _ = sample_loop.await;
        let live = tokio::task::spawn_blocking(move || engine.join()).await;
        // Stage 1: the table-reported positions measured so far go with the
        // recording (also when the run failed: nothing measured is lost).
        if let Some(shared) = &s1_live {
            let recorded = shared.lock().unwrap_or_else(|e| e.into_inner()).recorded.clone();
            capture
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .set_extra(crate::stage1::SIDECAR_KEY, crate::stage1::positions_to_sidecar(&recorded));
        }
        let meta = {
            let w = Arc::try_unwrap(capture).map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()));
            match w {
                Ok(w) => w.finish().map_err(RunError::Capture),
                Err(shared) => {
                    let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
                    g.flush().map_err(RunError::Capture).map(|()| g.meta().clone())
                }
            }
        };
        if let Err(e) = &meta {
            tracing::error!("capture {}: {e}", capture_path.display());
        }
        rig.sim = None;
        let report = exec_result?;
        if let Ok(Err(e)) = source_result {
            tracing::warn!("IMU source ended with: {e}");
        }
        match live {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => return Err(RunError::Live(e)),
            _ => return Err(RunError::EngineStopped),
        }
        meta?;
        Ok(report)
    }

    /// The second pass(es): the engine over the recorded capture, the same
    /// computation `station replay` does, so both give the same numbers.
    async fn final_pass(
        &self,
        plan: Plan,
        table: Option<String>,
        capture_path: &Path,
        report: ExecReport,
    ) -> Result<Completed, RunError> {
        let (station, cfg, spec, run_id) = (self.station, &self.station.cfg, self.spec, self.id);
        station.hub.update_status(|s| s.state = State::Finishing);
        station.notifier.status(&format!("run {run_id}: final pass over the capture"));
        if plan.accel {
            return self.final_stage1(capture_path, table.as_deref(), &report).await;
        }
        if let Some(t) = plan.target {
            return self.final_verify(capture_path, table, &report, t).await;
        }
        let stage1 = plan.stage1;
        let mut result = {
            let cfg = cfg.clone();
            let path = capture_path.to_path_buf();
            let s1 = stage1.as_ref().map(|r| r.params().clone());
            let notifier = station.notifier.clone();
            // The same computation as `station replay`, the watchdog fed as it moves.
            tokio::task::spawn_blocking(move || {
                let alive = || notifier.watchdog();
                let capture = crate::replay::Capture::open(&path, false)?;
                crate::replay::stage2(&cfg, &capture, s1.as_ref(), cfg.filter.passes, &mut |_, _| alive(), &alive)
            })
            .await
            .map_err(RunError::FinalPass)??
        };
        release_freed_memory();
        result.imu = spec.unit.clone();
        if let Some(r) = &stage1 {
            r.mark_applied(&mut result);
        }
        self.note_run(&mut result, capture_path, table, &report);
        let path = write_result(cfg, run_id, &result);
        Ok((result, path))
    }

    /// What a stage-2 or verification result says of the run that made it
    /// (in this order): its id, who made it, the mode, the capture, the
    /// table, the executor's report.
    fn note_run(&self, result: &mut CalibrationResult, capture: &Path, table: Option<String>, report: &ExecReport) {
        result.run.insert("run_id".into(), self.id.into());
        record_who(&self.station.cfg, self.spec, result);
        result.run.insert("mode".into(), self.mode.name().into());
        result.run.insert("capture".into(), capture.display().to_string().into());
        if let Some(t) = table {
            result.run.insert("table".into(), t.into());
        }
        result.run.insert("executor".into(), serde_json::to_value(report).unwrap_or_default());
    }

    /// Stage 1's final pass: stage 1 over the recorded capture (what
    /// `station replay --stage accel` computes, so both give the same
    /// numbers), stored for the unit.
    async fn final_stage1(
        &self,
        capture: &Path,
        table: Option<&str>,
        report: &ExecReport,
    ) -> Result<Completed, RunError> {
        let (station, cfg, run_id, mode) = (self.station, &self.station.cfg, self.id, self.mode);
        let (c, p, notifier) = (cfg.clone(), capture.to_path_buf(), station.notifier.clone());
        let (_, mut result) = tokio::task::spawn_blocking(move || {
            crate::replay::stage1(&c, &crate::replay::Capture::open(&p, false)?, &|| notifier.watchdog())
        })
        .await
        .map_err(RunError::FinalPass)??;
        release_freed_memory();
        result.run.insert("mode".into(), mode.name().into());
        if let Some(t) = table {
            result.run.insert("table".into(), t.into());
        }
        result.run.insert("executor".into(), serde_json::to_value(report).unwrap_or_default());
        // The stage-1 record is what stage 2 applies; when it cannot be
        // written the result is still kept (in the store) and the run says so.
        match crate::stage1::store::save(&cfg.store.results_dir, &result, &crate::store::now_rfc3339()) {
            Ok(record) => {
                let row = crate::stage1::store::to_row(&record, &cfg.station.resolved_name());
                if let Err(e) = station.store(|s| s.save_stage1(&row)) {
                    tracing::warn!("the stage-1 record is in {} but not in the store: {e}", record.path.display());
                }
                let result = record.result;
                let path = write_result(cfg, run_id, &result);
                Ok((result, path))
            }
            Err(e) => Ok((result, Err(format!("the stage-1 record for stage 2 was not saved: {e}")))),
        }
    }

    /// A verification's final pass: the navigation over the recorded
    /// capture with and without the compensation, stored in the run's
    /// result (`run.verification`).
    async fn final_verify(
        &self,
        capture: &Path,
        table: Option<String>,
        report: &ExecReport,
        target: verify::Target,
    ) -> Result<Completed, RunError> {
        let (station, cfg, spec, run_id) = (self.station, &self.station.cfg, self.spec, self.id);
        let (c, p, notifier) = (cfg.clone(), capture.to_path_buf(), station.notifier.clone());
        let v = tokio::task::spawn_blocking(move || verify::verify_recorded(&c, &p, &target, &|| notifier.watchdog()))
            .await
            .map_err(RunError::FinalPass)?
            .map_err(RunError::Verification)?;
        release_freed_memory();
        tracing::info!(
            run = run_id,
            verified_run = v.verified.run,
            drift_nmi_h = v.with_comp.metrics.drift_nmi_h,
            drift_without_comp_nmi_h = v.without_comp.metrics.drift_nmi_h,
            passed = v.passed(),
            "verification"
        );
        let mut result = CalibrationResult::new(spec.unit.clone());
        result.run.insert("stage".into(), crate::verify::station::STAGE.into());
        self.note_run(&mut result, capture, table, report);
        result.run.insert(
            crate::verify::station::RESULT_KEY.into(),
            serde_json::to_value(&v).map_err(RunError::VerificationEncode)?,
        );
        let path = write_result(cfg, run_id, &result);
        Ok((result, path))
    }

    /// The run's end in the store (tried twice), the capture's digest, the
    /// spec verdict, and the result told to the hub.
    async fn store(self, outcome: Result<Completed, RunError>, shutdown: &CancellationToken) -> RunResult {
        let (station, cfg, run_id) = (self.station, &self.station.cfg, self.id);
        let (status, result, result_file) = match outcome {
            Ok((result, file)) => (RunStatus::Completed, Some(result), Some(file)),
            Err(_) if shutdown.is_cancelled() => (RunStatus::Interrupted, None, None),
            Err(RunError::Exec(ExecError::Aborted)) => (RunStatus::Aborted, None, None),
            Err(e) => (RunStatus::Failed(e.to_string()), None, None),
        };
        match &status {
            RunStatus::Completed => tracing::info!(run = run_id, "run completed"),
            RunStatus::Failed(r) => tracing::error!(run = run_id, "run failed: {r}"),
            s => tracing::warn!(run = run_id, "run {s}"),
        }
        let (result_path, unwritten) = match result_file {
            Some(Ok(p)) => (Some(p), None),
            Some(Err(why)) => (None, Some(why)),
            None => (None, None),
        };
        let capture_path = self.capture_path;
        if let Some(p) = &capture_path {
            record_capture_digest(station, run_id, p).await;
        }
        let mut result = result;
        if let Some(r) = &mut result {
            // The certificate says when the shared store was away at the end
            // of the run: asked now (bounded by store.connect_timeout_s).
            let store = station.store.clone();
            let _ = tokio::task::spawn_blocking(move || store.lock().unwrap_or_else(|e| e.into_inner()).flush()).await;
            let health = station.store_health();
            if let Some(why) = &health.server_error {
                r.run.insert(
                    "store_queued".into(),
                    serde_json::json!({
                        "queued": health.queued,
                        "reason": why,
                        "note": "stored in the station's local queue; delivered to the shared store when it is back",
                    }),
                );
            }
        }
        let json = result.as_ref().map(|r| r.to_json_pretty());
        // The row always ends: a store that failed once is tried again.
        let mut stored = station.store(|s| s.finish(run_id, &status, json.as_deref(), result_path.as_deref()));
        if let Err(e) = &stored {
            tracing::warn!("cannot record the end of run {run_id}: {e}; trying again");
            tokio::time::sleep(Duration::from_secs(1)).await;
            stored = station.store(|s| s.finish(run_id, &status, json.as_deref(), result_path.as_deref()));
        }
        let mut reason = status.reason().map(str::to_string);
        match (&stored, &unwritten) {
            (Ok(()), Some(why)) => {
                let msg = format!(
                    "the result file could not be written ({why}); the result is kept in the store: \
                     `station results show {run_id}` or `station results export {run_id}`"
                );
                station.hub.publish(Message::warning(msg.clone()));
                reason = Some(msg);
            }
            (Err(e), _) => {
                tracing::error!("cannot record the end of run {run_id}: {e}");
                let kept = match (&result_path, &json) {
                    (Some(p), _) => format!("the result is in {}", p.display()),
                    (None, Some(j)) => {
                        // Neither file nor store: the journal keeps it.
                        tracing::error!(run = run_id, "result of run {run_id}, stored nowhere else:\n{j}");
                        "the result is printed in the log".to_string()
                    }
                    (None, None) => "there is no result".to_string(),
                };
                let msg = format!("the store could not record the end of run {run_id} ({e}); {kept}");
                station.hub.publish(Message::warning(msg.clone()));
                reason = Some(reason.map_or(msg.clone(), |r| format!("{r}; {msg}")));
            }
            _ => {}
        }
        let mut spec_failures = result.as_ref().map(|r| crate::report::spec_failures(r, &cfg.spec)).unwrap_or_default();
        // A verification that fails its rule is out of spec too (exit code, status line).
        if let Some(v) = result.as_ref().and_then(crate::verify::station::RunVerification::of_result) {
            if !v.passed() {
                spec_failures.push(format!("verification: {}", v.rule_text()));
            }
        }
        let rr = RunResult {
            run: run_id,
            status: status.name().into(),
            reason,
            result_path: result_path.map(|p| p.display().to_string()),
            capture_path: capture_path.map(|p: PathBuf| p.display().to_string()),
            spec_failures,
            result: result.map(Arc::new),
        };
        station.hub.publish(Message::Result(rr.clone()));
        station.hub.update_status(|s| {
            s.state = State::Idle;
            s.prompt = None;
        });
        station.refresh_store_status();
        station.notifier.status(&format!("idle; run {run_id} {}", status));
        rr
    }
}

/// The capture's size and SHA-256 into the run's row (the capture stays here).
async fn record_capture_digest(station: &Station, run_id: i64, capture: &Path) {
    let p = capture.to_path_buf();
    match tokio::task::spawn_blocking(move || crate::store::file_digest(&p)).await {
        Ok(Ok((size, sha))) => {
            if let Err(e) = station.store(|s| s.set_capture_digest(run_id, size, &sha)) {
                tracing::warn!(run = run_id, "cannot record the capture's digest: {e}");
            }
        }
        Ok(Err(e)) => {
            tracing::warn!(run = run_id, capture = %capture.display(), "cannot read the capture for its digest: {e}")
        }
        Err(e) => tracing::warn!(run = run_id, "capture digest: {e}"),
    }
}

/// Hand the final passes' freed memory back to the system. Measured by
/// examples/soak.rs: without it RSS grew after each run (12.9, 37.9, 58.5
/// MB). The rest of the growth was malloc arenas (main.rs: one arena) and
/// SQLite's page cache (store::sqlite: 256 KiB).
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free pages of the allocator's own
    // heaps to the kernel; mallinfo2 only reads its counters. Neither takes
    // pointers; both are thread-safe.
    unsafe {
        let before = libc::mallinfo2();
        libc::malloc_trim(0);
        let after = libc::mallinfo2();
        // In use (small + mmapped chunks) against what the heaps hold: says
        // whether RSS after a run is live data or the allocator's free lists.
        tracing::debug!(
            in_use_mb = (after.uordblks + after.hblkhd) as f64 / 1e6,
            heap_mb = (after.arena + after.hblkhd) as f64 / 1e6,
            free_before_trim_mb = before.fordblks as f64 / 1e6,
            free_after_trim_mb = after.fordblks as f64 / 1e6,
            "memory after the final passes"
        );
    }
}

/// What stage 1 needs before anything is started: the precise table, a
/// valid `[stage1]` path on it, a usable serial number.
fn stage1_preflight(cfg: &Config, serial: &str) -> Result<(), RunError> {
    if cfg.table.kind == TableKind::None {
        return Err(RunError::Stage1NeedsTable);
    }
    let issues = cfg.stage1.check_path(&cfg.table);
    if !issues.is_empty() {
        return Err(RunError::Stage1Path(issues));
    }
    crate::stage1::store::unit_dir(&cfg.store.results_dir, serial)?;
    Ok(())
}

fn write_result(cfg: &Config, run_id: i64, result: &CalibrationResult) -> Result<PathBuf, String> {
    let dir = &cfg.store.results_dir;
    std::fs::create_dir_all(dir).map_err(|e| format!("store.results_dir {}: {e}", dir.display()))?;
    let path = dir.join(format!("{}-run{run_id}.json", result.imu.serial_number));
    // Written whole or not at all, and no temporary file left either way.
    station_drivers::atomic::write_atomically(&path, result.to_json_pretty().as_bytes())
        .map_err(|e| format!("{}: {e}", path.display()))
        .map(|()| path)
}

/// Why a run failed: the step that failed, with the error it met. The text
/// is what the run's row, `status` and `station run` say.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(
        "stage 1 needs the precise rate table as the attitude reference (table-reported angles), but \
         table.kind = \"none\": an operator fixture is not supported for stage 1 in this build (its attitude \
         is not known to the arcseconds stage 1 needs); set table.kind to the table (\"tcp\", \"serial\" or \"sim\")"
    )]
    Stage1NeedsTable,
    #[error(
        "the [stage1] positions cannot run on this table:\n{}",
        .0.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n")
    )]
    Stage1Path(Vec<crate::config::ConfigIssue>),
    /// The unit's stage-1 directory, or the stage-1 record stage 2 applies.
    #[error(transparent)]
    Stage1Store(#[from] crate::stage1::store::Stage1StoreError),
    /// A verification with no stage-2 result to verify (what to do is in the text).
    #[error("{0}")]
    NothingToVerify(String),
    /// A place the run writes is not writable or has no room (`daemon::preflight`).
    #[error(transparent)]
    Storage(#[from] super::preflight::StorageError),
    /// The simulated devices did not start.
    #[error("{0}")]
    Simulator(String),
    #[error("capture.dir {}: {source}", .dir.display())]
    CaptureDir {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The raw capture could not be created, flushed or closed.
    #[error(transparent)]
    Capture(#[from] station_drivers::imu::capture::CaptureError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error(transparent)]
    Table(#[from] station_drivers::table::TableError),
    #[error("cannot start the engine thread: {0}")]
    EngineThread(#[source] std::io::Error),
    #[error(transparent)]
    Exec(#[from] ExecError),
    /// The live engine (or stage-1 accumulator, or front-end) stopped with an error.
    #[error("engine: {0}")]
    Live(#[source] LiveError),
    #[error("engine: the engine thread stopped unexpectedly")]
    EngineStopped,
    /// The final pass's thread did not come back (it panicked or was cancelled).
    #[error("engine: {0}")]
    FinalPass(#[source] tokio::task::JoinError),
    #[error(transparent)]
    Replay(#[from] crate::replay::ReplayError),
    /// A verification's final pass failed (what failed is in the text).
    #[error("engine: {0}")]
    Verification(String),
    #[error("engine: {0}")]
    VerificationEncode(#[source] serde_json::Error),
}

/// Dry runs: confirm each prompt as it comes (the executor still waits for
/// the simulated operator's motion and the engine's "still").
fn spawn_auto_confirm(hub: Arc<Hub>, cancel: CancellationToken) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut status = hub.watch_status();
        loop {
            if status.borrow_and_update().prompt.as_ref().is_some_and(|p| p.confirm) {
                let _ = hub.confirm();
            }
            tokio::select! {
                _ = cancel.cancelled() => return,
                r = status.changed() => if r.is_err() { return },
            }
        }
    })
}
