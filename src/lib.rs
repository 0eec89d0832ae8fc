//! The IMU calibration station: library half of the `station` binary.
//!
//! The layers, outermost first, each with its one rule:
//!
//! - `cli`: one file per subcommand; arguments, printing, exit codes
//!   (`cli::exit`), finding the config (`cli::locate`). Nothing below it prints.
//! - `daemon`: the run as tokio tasks (IMU source, sample loop, engine
//!   thread, executor, control socket, sd_notify); the only async room
//!   besides `control` and the drivers. `daemon::preflight` checks storage
//!   before anything moves.
//! - `control`: the control-socket protocol (docs/control-protocol.md), its
//!   server, client and the hub that joins a run to its watchers.
//! - `path`: the path as data (`compile`) and the executor that drives the
//!   table or prompts the operator through it.
//! - `replay`: the one place a capture becomes a result (stage 1 and 2),
//!   used by `station replay` and the daemon's final passes alike.
//! - `engine`: the pure calibration engine: no I/O, no clock, no tokio;
//!   samples in, events and a result out (docs/method.md).
//! - `stage1`: the multi-position accelerometer calibration and its record store
//!   (its command-line side, which runs the station, is `cli::stage1`).
//! - `web`: the page beside the table (`[web]`): an HTTP server over the
//!   same hub as the control socket, its page compiled in (docs/web.md).
//! - `noise`: Allan variance of still stretches and the IEEE 952 noise terms
//!   (pure, like the engine; `station noise`).
//! - `verify`: the navigation acceptance test: alignment and free-inertial
//!   navigation of a static capture with the compensation file applied
//!   (pure; `station verify`).
//! - `report`, `export`: the certificate, history and the files that leave the station.
//! - `store`: the run database (SQLite) and its one-station lock.
//! - `config` (station.toml, docs/icd.md section 4), `result` (the result
//!   file, section 5, and the rule for a serial number), `simrun` (the
//!   simulated station's offline runs), `logging`.
//!
//! Drivers (serial, CAN, captures, the table client) and the simulator are
//! in the `station-drivers` crate.

pub mod cli;
pub mod config;
pub mod control;
pub mod daemon;
pub mod engine;
pub mod export;
pub mod logging;
pub mod noise;
pub mod path;
pub mod replay;
pub mod report;
pub mod result;
pub mod simrun;
pub mod stage1;
pub mod store;
pub mod svg;
pub mod verify;
pub mod web;

pub use station_drivers as drivers;
