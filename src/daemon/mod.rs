//! The station's async shell: one run is the IMU source with its raw
//! capture tee, the engine on its own thread behind a bounded channel, the
//! path executor over the table or the operator, and the store; the control
//! socket and systemd see it through the [`Hub`] and the [`Notifier`].
//!
//! Shutdown comes from one [`CancellationToken`] handed in by `main`
//! (SIGTERM/SIGINT): the table is stopped, the capture flushed and the run
//! marked interrupted. An abort (over the socket or Ctrl-C in the
//! foreground) ends the run as aborted.
//!
//! The rooms: this file is the façade ([`Station`], [`serve`]); `run.rs`
//! is one run's life, phase by phase; `source.rs` the sample loop from the
//! IMU source to the engine thread; `engine_thread.rs` the live engine (or
//! stage-1 accumulator) on its thread; `verify.rs` the verify stage's
//! live side and final pass; `sim.rs` the in-process simulated devices;
//! `preflight.rs` the storage checks; `notify.rs` systemd.

mod engine_thread;
pub mod notify;
pub mod preflight;
mod run;
pub mod sim;
mod source;
pub mod verify;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use crate::config::{Config, TableKind};
use crate::control::{Hub, RunMode, RunResult, Stage, State};
use crate::path::Op;
use crate::result::UnitIdent;
use crate::store::RunStore;

pub use notify::Notifier;

/// What to run.
#[derive(Debug, Clone)]
pub struct JobSpec {
    pub stage: Stage,
    pub mode: Option<RunMode>,
    pub unit: UnitIdent,
    /// Who runs it (`station run --operator`, `ctl start --operator`):
    /// recorded in the result (`run.operator`) and on the certificate.
    pub operator: Option<String>,
}

/// An operator's name as it may be stored and printed: 1 to 64 characters,
/// no control characters, not only blanks.
pub fn check_operator_name(name: &str) -> Result<(), String> {
    if name.trim().is_empty() || name.chars().count() > 64 || name.chars().any(char::is_control) {
        return Err(format!(
            "operator name {:?}: give 1 to 64 printable characters (e.g. --operator \"A. Smith\")",
            name.chars().take(80).collect::<String>()
        ));
    }
    Ok(())
}

/// The mode a config implies when none is asked for.
pub fn default_mode(cfg: &Config) -> RunMode {
    let ops = crate::path::compile(&cfg.path, &cfg.table);
    let remounts = ops.iter().any(|op| matches!(op, Op::Reorient { .. }));
    match (cfg.table.kind, remounts) {
        (TableKind::None, _) => RunMode::Operator,
        (_, true) => RunMode::Mixed,
        _ => RunMode::Table,
    }
}

/// The long-lived parts: config, run history, hub, systemd link.
pub struct Station {
    pub cfg: Config,
    pub hub: Arc<Hub>,
    pub store: Arc<Mutex<Box<dyn RunStore>>>,
    pub notifier: Arc<Notifier>,
    /// Confirm prompts automatically once the unit is still (a dry run on
    /// the simulator, where the simulated operator does the moving).
    pub auto_confirm: bool,
    /// One station per store, for as long as this one lives.
    _lock: crate::store::StoreLock,
}

#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Locked(#[from] crate::store::LockError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error(transparent)]
    Control(#[from] crate::control::server::ControlError),
    #[error(transparent)]
    Web(#[from] crate::web::WebError),
}

impl Station {
    /// Open the store and mark runs a crash left `running` as interrupted.
    pub fn open(cfg: Config, hub: Arc<Hub>) -> Result<Self, DaemonError> {
        // First: nothing (a run row, the table, the socket) before the store is ours.
        let lock = crate::store::StoreLock::acquire(&cfg.store.database)?;
        let store = crate::store::open_station(&cfg)?;
        let cut_off = store.mark_interrupted()?;
        if !cut_off.is_empty() {
            tracing::warn!(runs = ?cut_off, "runs cut off by a crash or power loss are marked interrupted");
        }
        let station = Self {
            cfg,
            hub,
            store: Arc::new(Mutex::new(store)),
            notifier: Arc::new(Notifier::from_env()),
            auto_confirm: false,
            _lock: lock,
        };
        station.refresh_store_status();
        Ok(station)
    }

    fn store<T>(&self, f: impl FnOnce(&dyn RunStore) -> Result<T, crate::store::StoreError>) -> Result<T, String> {
        let s = self.store.lock().unwrap_or_else(|e| e.into_inner());
        f(&**s).map_err(|e| e.to_string())
    }

    /// The store's state for `status`: its kind, the local queue, the server.
    pub fn store_health(&self) -> crate::store::StoreHealth {
        self.store.lock().unwrap_or_else(|e| e.into_inner()).health()
    }

    /// Put the store's state into `status` when it changed (the queue
    /// grows while the server is away and empties when it is back).
    pub fn refresh_store_status(&self) {
        let h = self.store_health();
        if self.hub.status().store.as_ref() != Some(&h) {
            if let Some(why) = &h.server_error {
                tracing::warn!(queued = h.queued, "shared store away ({why}): records wait in the local queue");
            }
            self.hub.update_status(|s| s.store = Some(h));
        }
    }
}

/// `station daemon`: serve the control socket and run jobs on request until shutdown.
pub async fn serve(cfg: Config, shutdown: CancellationToken) -> Result<(), DaemonError> {
    let (hub, mut commands) = Hub::new();
    // The store first: a second daemon on it is refused before it touches the socket.
    let socket = cfg.control.socket.clone();
    let station = Arc::new(Station::open(cfg, hub.clone())?);
    let listener = crate::control::server::bind(&socket)?;
    let server = tokio::spawn(crate::control::server::serve(listener, socket.clone(), hub.clone(), shutdown.clone()));
    // The page (`[web]`), when configured: the same hub as the socket.
    let web = crate::web::start(&station.cfg, hub.clone(), station.store.clone(), shutdown.clone()).await?;
    tracing::info!(socket = %socket.display(), "station daemon ready");
    station.notifier.ready("idle");
    let mut watchdog =
        tokio::time::interval(station.notifier.watchdog_interval().map_or(Duration::from_secs(5), |d| d / 2));
    let mut job: Option<(tokio::task::JoinHandle<RunResult>, CancellationToken)> = None;
    loop {
        let job_done = async {
            match job.as_mut() {
                Some((h, _)) => {
                    let _ = h.await;
                }
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = job_done => job = None,
            _ = watchdog.tick() => {
                // Between runs the supervisor is the loop; during a run the sample loop feeds it.
                if job.is_none() {
                    station.notifier.watchdog();
                }
                station.refresh_store_status();
            }
            cmd = commands.recv() => match cmd {
                None => break,
                Some(crate::control::hub::ControlCommand::Start(req, reply)) => {
                    if job.is_some() {
                        let run = hub.status().run.map(|r| format!("run {r}")).unwrap_or_else(|| "a run".into());
                        let _ = reply.send(Err(format!("{run} is in progress; `abort` it first")));
                        continue;
                    }
                    let unit = req.unit.clone().unwrap_or_default();
                    let spec = JobSpec {
                        stage: req.stage,
                        mode: req.mode,
                        unit: UnitIdent {
                            model: unit.model.unwrap_or_else(|| station.cfg.imu.model.clone()),
                            serial_number: unit.serial_number.unwrap_or_else(|| station.cfg.imu.serial_number.clone()),
                        },
                        operator: req.operator.clone(),
                    };
                    if let Err(e) = spec.unit.check() {
                        let _ = reply.send(Err(format!("unit: {e}")));
                        continue;
                    }
                    if let Some(Err(e)) = spec.operator.as_deref().map(check_operator_name) {
                        let _ = reply.send(Err(e));
                        continue;
                    }
                    let abort = CancellationToken::new();
                    let (st, a, s) = (station.clone(), abort.clone(), shutdown.clone());
                    hub.update_status(|s| s.state = State::Starting);
                    let handle = tokio::spawn(async move { st.run_job(spec, a, s).await });
                    job = Some((handle, abort));
                    let _ = reply.send(Ok(hub.status()));
                }
                Some(crate::control::hub::ControlCommand::Abort(reason, reply)) => match &job {
                    Some((_, abort)) => {
                        tracing::warn!(reason = reason.as_deref().unwrap_or("-"), "abort requested");
                        abort.cancel();
                        let _ = reply.send(Ok(hub.status()));
                    }
                    None => {
                        let _ = reply.send(Err("no run to abort".into()));
                    }
                },
            },
        }
    }
    station.notifier.stopping();
    if let Some((h, _)) = job.take() {
        // The run sees the same shutdown token: it stops the table, flushes and marks itself interrupted.
        let _ = h.await;
    }
    let _ = server.await;
    if let Some(w) = web {
        let _ = w.task.await;
    }
    Ok(())
}
