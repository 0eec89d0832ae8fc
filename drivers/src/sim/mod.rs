//! The simulated station: truth physics, the IMU on shock absorbers, the
//! rate table. Written independently of the engine's navigation code, from
//! docs/conventions.md: two implementations that must agree are a test.
//!
//! - [`world`]: Earth rate, WGS-84 normal gravity, rotations.
//! - [`geometry`]: table geometry, the table's own attitude error, axis profiles.
//! - [`imu`]: [`SimImu`], one `Sample` per step from any [`Motion`].
//! - [`timeline`]: a whole path laid out in time (table or operator), offline.
//! - [`table`]: [`SimTable`], the docs/icd.md section 6 dialect (`handle_line`) moving the axes.
//! - [`server`]: [`SimServer`], the IMU on a pty and the table on TCP and a pty.
//! - [`flicker`]: 1/f bias noise (the IEEE 952 bias instability) for gyros and accelerometers.
//! - [`faults`]: dropped samples, corrupted bytes, garbage bursts (counted).
//!
//! The station side (`station::simrun`) maps `station.toml` onto these:
//! `simulate` runs a path offline, `serve_config` + [`SimServer::start`]
//! serve the live devices (`station sim serve`, or in-process).
//!
//! "sim" in four places, one job each: `station_drivers::sim` is the
//! simulator (physics, the simulated IMU and table, their servers; it knows
//! nothing of `station.toml`); `station::simrun` maps the station's config
//! onto it (the offline run, the truth, the devices' [`ServeConfig`]);
//! `station::daemon::sim` starts its devices in-process for a run with
//! `interface.kind` or `table.kind = "sim"`; `station::cli::sim` is the
//! `station sim` command.
//!
//! Mounting: the default table geometry (inner axis 45 deg between body x
//! and y, z up at zero) turns about an axis with components on x and y and,
//! with the vertical outer axis, reaches z-up and the x-y diagonal up with no
//! re-mount; body z can only be brought horizontal by the inner axis, so a
//! path that also needs x or y up uses re-mounts (`up` on a table step),
//! which the simulator performs as a hand re-mount on the table.
//!
//! Not modelled: translational absorber modes, gyro g-sensitivity, clock
//! drift, the lever arm's share of absorber sway.

mod config;
pub mod draw;
pub mod faults;
pub mod flicker;
pub mod geometry;
pub mod imu;
pub mod server;
pub mod table;
pub mod timeline;
pub mod world;

pub use config::{
    LowerMisalignmentArcsec, MisalignmentArcsec, SimAbsorberConfig, SimAccelConfig, SimConfig, SimDitherConfig,
    SimFaultConfig, SimGyroConfig, SimOperatorConfig, SimTableConfig, SimTemperatureConfig,
};
pub use geometry::{AxisMotion, TableGeometry};
pub use imu::{ImuNominal, Motion, Pose, SimImu, TruthIncrement};
pub use server::{ServeConfig, ServeStats, SimServer};
pub use table::SimTable;
pub use timeline::{OperatorTimelineBuilder, StepMark, StillDwell, TableAxis, TableTimelineBuilder};
pub use world::Site;
