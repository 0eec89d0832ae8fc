//! The simulated station, started in-process for `interface.kind = "sim"`
//! and/or `table.kind = "sim"`: the simulated IMU on a pty (a mock serial
//! device) and the simulated rate table on loopback TCP, accelerated by
//! `sim.speedup`.

use std::path::PathBuf;

use tokio_util::sync::CancellationToken;

use crate::config::Config;
use crate::path::executor::OperatorHands;

pub struct SimDevices {
    imu_device: PathBuf,
    table_address: String,
}

impl SimDevices {
    pub async fn start(_cfg: &Config, _cancel: &CancellationToken) -> Result<Self, String> {
        Err("the simulated station is not available in this build".into())
    }

    pub fn imu_device(&self) -> PathBuf {
        self.imu_device.clone()
    }

    pub fn table_address(&self) -> String {
        self.table_address.clone()
    }

    pub fn hands(&self) -> Option<&dyn OperatorHands> {
        None
    }
}
