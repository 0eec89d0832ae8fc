//! The simulated station: truth physics, the IMU on shock absorbers, the
//! rate table. Written independently of the engine's navigation code, from
//! docs/conventions.md: two implementations that must agree are a test.
//!
//! - [`world`]: Earth rate, WGS-84 normal gravity, rotations.
//! - [`geometry`]: table geometry, the table's own attitude error, axis profiles.
//! - [`imu`]: [`SimImu`], one `Sample` per step from any [`Motion`].
//! - [`timeline`]: a whole path laid out in time (table or operator), offline.

mod config;
pub mod faults;
pub mod geometry;
pub mod imu;
pub mod server;
pub mod table;
pub mod timeline;
pub mod world;

pub use config::{
    MisalignmentArcsec, SimAbsorberConfig, SimAccelConfig, SimConfig, SimDitherConfig, SimFaultConfig, SimGyroConfig,
    SimOperatorConfig, SimTableConfig, SimTemperatureConfig,
};
pub use geometry::{AxisMotion, TableGeometry};
pub use imu::{ImuNominal, Motion, Pose, SimImu, TruthIncrement};
pub use server::{ServeConfig, ServeStats, SimServer};
pub use table::SimTable;
pub use timeline::{OperatorTimelineBuilder, StepMark, StillDwell, TableAxis, TableTimelineBuilder};
pub use world::Site;
