//! The simulated station, started in-process for `interface.kind = "sim"`
//! and/or `table.kind = "sim"`: the simulated IMU on a pty (a mock serial
//! device behind a stable symlink) and the simulated rate table on loopback
//! TCP, accelerated by `sim.speedup`. With `table.kind = "none"` the
//! simulator also plays the operator ([`OperatorHands`]).
//!
//! "sim" in four places, one job each: `station_drivers::sim` is the
//! simulator (physics, the simulated IMU and table, their servers; it knows
//! nothing of `station.toml`); `station::simrun` maps the station's config
//! onto it (the offline run, the truth, the devices' `ServeConfig`);
//! `station::daemon::sim` starts its devices in-process for a run with
//! `interface.kind` or `table.kind = "sim"`; `station::cli::sim` is the
//! `station sim` command.

use std::path::PathBuf;
use std::sync::Arc;

use tokio_util::sync::CancellationToken;

use station_drivers::sim::server::{ServeConfig, SimServer};

use crate::config::{Config, TableKind};
use crate::path::executor::OperatorHands;
use crate::path::{BodyAxis, Op};

pub struct SimDevices {
    server: Arc<SimServer>,
    hands: Option<SimHands>,
    link: PathBuf,
}

/// The simulated operator: on a leveled base, or re-mounting on the table.
struct SimHands(Arc<SimServer>, bool);

impl OperatorHands for SimHands {
    fn perform(&self, op: &Op) {
        let on_table = self.1;
        let r = match op {
            Op::Turn { deg, rate_deg_s, .. } if !on_table => self.0.operator_turn(*deg, *rate_deg_s),
            Op::Reorient { up, inner_axis, .. } if on_table => {
                self.0.table_remount(up.vector(), inner_axis.map(BodyAxis::vector))
            }
            Op::Reorient { up, mark_axis, .. } => {
                self.0.operator_reorient(up.vector(), mark_axis.map(BodyAxis::vector))
            }
            _ => return,
        };
        if let Err(e) = r {
            tracing::warn!("simulated operator: {e}");
        }
    }
}

impl SimDevices {
    pub async fn start(cfg: &Config, _cancel: &CancellationToken) -> Result<Self, String> {
        let operator = cfg.table.kind == TableKind::None;
        // The symlink the source opens; the simulator re-points it when the
        // device comes back after a simulated unplug.
        let dir =
            cfg.control.socket.parent().filter(|d| !d.as_os_str().is_empty()).map_or(PathBuf::from("."), PathBuf::from);
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        // One per simulated station: runs in one process (tests) may overlap.
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let link = dir.join(format!("sim-imu-{}-{n}", std::process::id()));
        // The config's devices (`operator` among them), the table on a free loopback port.
        let serve = ServeConfig {
            table_address: (cfg.table.kind == TableKind::Sim).then(|| "127.0.0.1:0".to_string()),
            imu_link: Some(link.clone()),
            ..crate::simrun::devices_config(cfg)
        };
        let server = SimServer::start(serve).map_err(|e| format!("the simulated station: {e}"))?;
        let server = Arc::new(server);
        tracing::info!(
            imu = %server.imu_path().display(),
            table = ?server.table_addr(),
            speedup = cfg.sim.speedup,
            "simulated station started"
        );
        // The simulator plays the operator for hand turns and re-mounts.
        let hands = (operator || cfg.table.kind == TableKind::Sim).then(|| SimHands(server.clone(), !operator));
        Ok(Self { server, hands, link })
    }

    pub fn imu_device(&self) -> PathBuf {
        self.server.imu_path()
    }

    pub fn table_address(&self) -> String {
        self.server.table_addr().map(|a| a.to_string()).unwrap_or_default()
    }

    pub fn hands(&self) -> Option<&dyn OperatorHands> {
        self.hands.as_ref().map(|h| h as &dyn OperatorHands)
    }
}

impl Drop for SimDevices {
    fn drop(&mut self) {
        // The server stops when its last handle goes (the hands hold one).
        self.hands = None;
        let _ = std::fs::remove_file(&self.link);
    }
}
