//! `[table]`: the rate table the station drives (or none: an operator) and
//! how the IMU is mounted on it. A leaf of the config: the path, stage 1,
//! the simulator and the daemon read it without the whole `station.toml`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use station_drivers::sim::TableGeometry;

use crate::engine::check::Checker;

/// How the unit is turned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableKind {
    /// The simulated rate table, served on loopback TCP.
    Sim,
    /// A real table over TCP (`address`).
    Tcp,
    /// A real table over a serial line (`device`, 9600 8N1).
    Serial,
    /// No table: an operator turns the unit by hand on a leveled base.
    None,
}

/// The rate table and how the IMU is mounted on it. The same geometry is
/// used by the path planner, the executor and the simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TableConfig {
    pub kind: TableKind,
    /// Number of axes: 1 (outer, vertical) or 2 (outer vertical, inner horizontal).
    pub axes: u8,
    pub address: String,
    pub device: PathBuf,
    /// The inner axis as a direction in the IMU body frame (normalised on use).
    /// The default, 45 deg between x and y, lets rotations about the
    /// horizontal inner axis excite all three scale factors with no re-mount.
    pub inner_axis_body: [f64; 3],
    /// The IMU body direction that points up with both axes at zero
    /// (perpendicular to `inner_axis_body`).
    pub up_body_at_zero: [f64; 3],
    pub rate_limit_deg_s: f64,
    pub accel_limit_deg_s2: f64,
    /// A move that has not completed after its profiled time plus this fails the run.
    pub move_timeout_margin_s: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            kind: TableKind::Sim,
            axes: 2,
            address: "127.0.0.1:9878".into(),
            device: PathBuf::from("/dev/ttyS0"),
            inner_axis_body: [std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2, 0.0],
            up_body_at_zero: [0.0, 0.0, 1.0],
            rate_limit_deg_s: 50.0,
            accel_limit_deg_s2: 20.0,
            move_timeout_margin_s: 20.0,
        }
    }
}

impl TableConfig {
    /// The geometry the path planner, the executor, stage 1 and the
    /// simulator share (`C_b^n`, docs/conventions.md).
    pub fn geometry(&self) -> TableGeometry {
        TableGeometry {
            axes: self.axes,
            inner_axis_body: self.inner_axis_body,
            up_body_at_zero: self.up_body_at_zero,
            rate_limit_deg_s: self.rate_limit_deg_s,
            accel_limit_deg_s2: self.accel_limit_deg_s2,
        }
    }

    pub fn check(&self, c: &mut Checker) {
        if !(1..=2).contains(&self.axes) {
            c.fail("axes", format!("{} axes: the station drives 1 or 2", self.axes));
        }
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let (a, u) = (self.inner_axis_body, self.up_body_at_zero);
        if !(norm(a).is_finite() && norm(a) > 1e-6) {
            c.fail("inner_axis_body", "must be a non-zero direction");
        }
        if !(norm(u).is_finite() && norm(u) > 1e-6) {
            c.fail("up_body_at_zero", "must be a non-zero direction");
        }
        let dot = (a[0] * u[0] + a[1] * u[1] + a[2] * u[2]) / (norm(a) * norm(u));
        if dot.abs() > 1e-3 {
            c.fail("up_body_at_zero", "must be perpendicular to inner_axis_body (the inner axis is horizontal)");
        }
        c.range("rate_limit_deg_s", self.rate_limit_deg_s, 0.1, 1000.0, "deg/s");
        c.range("accel_limit_deg_s2", self.accel_limit_deg_s2, 0.1, 1000.0, "deg/s^2");
        c.range("move_timeout_margin_s", self.move_timeout_margin_s, 1.0, 3600.0, "s");
        if self.kind == TableKind::Tcp
            && self.address.parse::<std::net::SocketAddr>().is_err()
            && !self.address.contains(':')
        {
            c.fail("address", format!("'{}' is not host:port", self.address));
        }
    }
}
