//! The station's edge: the devices it talks to, and their simulations.
//!
//! - [`imu`]: the IMU as the station sees it. Bottom first: `sample` (one
//!   decoded sample), the frame codecs `frame` (serial, docs/icd.md
//!   section 1) and `can_frame` (CAN, section 2) with no I/O, `capture`
//!   (capture files and their sidecar, section 3), `source` (what the live
//!   sources share), `serial` and `can` (the live sources, CAN transports).
//! - [`table`]: the rate-table client and its dialect (section 6): `axis`
//!   (axes and their status), `dialect` (commands, replies, the
//!   [`table::Dialect`] trait), `error`, `transport`, `acutrol`, `client`.
//! - [`sim`]: the simulated station (truth physics, IMU, table) and its
//!   live server.
//! - [`atomic`]: the one way a file is replaced (temporary, sync, rename).
//!
//! The one rule: nothing here knows the calibration; the station crate's
//! engine knows nothing of these but [`imu::Sample`].

pub mod atomic;
pub mod imu;
pub mod sim;
pub mod table;
