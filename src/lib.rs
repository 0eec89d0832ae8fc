//! The IMU calibration station: library half of the `station` binary.
//!
//! The code map: each top-level module, what it owns, and its one rule.
//! Outermost first. One rule for them all: no module imports a module that
//! imports it back, directly or through others (`tests/module_graph.rs`
//! checks both crates). So a parent `mod.rs` with children holds `mod`
//! declarations and `pub use` re-exports only; its own items live in a
//! child its siblings import by name (`engine::calibration`,
//! `store::types`, `control::protocol`, ...).
//!
//! - `cli`: one file per subcommand (its `Args` and `run`); arguments,
//!   printing, exit codes (`cli::exit`), finding the config (`cli::locate`),
//!   a report's source (`cli::source`). Rule: nothing below it prints.
//! - `daemon`: the run as tokio tasks (IMU source, sample loop, engine
//!   thread, executor, control socket, sd_notify; `daemon::preflight` checks
//!   storage before anything moves). `daemon/mod.rs` is the `Station` and
//!   `serve`; `daemon::run` one run's life, phase by phase; `daemon::source`
//!   the sample loop; `daemon::engine_thread` the live threads. Rule: a run
//!   always ends stored, with its outcome; device and data trouble never
//!   panic it.
//! - `web`: the page beside the table (`[web]`, docs/web.md): an HTTP
//!   server over the same hub as the control socket, its page compiled in.
//!   Rule: every request passes `web::auth` (token, read-only switch,
//!   same-origin) before its handler.
//! - `control`: the control-socket protocol (docs/control-protocol.md), its
//!   server, client and the hub that joins a run to its watchers. Rule: one
//!   request, one reply; what a client is told is the error's text.
//! - `path`: the path as data (`compile`) and the executor that drives the
//!   table or prompts the operator through it. Rule: the table is stopped
//!   (`:MODE:OFF ALL`) on any error.
//! - `replay`: the one place a capture becomes a result (stage 1 and 2),
//!   used by `station replay` and the daemon's final passes alike. Rule:
//!   same capture and config, bit-identical result.
//! - `engine`: the calibration engine (docs/method.md): samples in, events
//!   and a result out, configured by its own `EngineConfig` (site, `[imu]`,
//!   `[filter]`, dither stripping; `Config::engine()` builds it). Rule: pure
//!   and synchronous: no I/O, no clock, no tokio; it imports only its own
//!   modules, `result`, the drivers' `Sample` and nalgebra (the full list,
//!   with why, is `ENGINE_MAY_IMPORT` in `tests/module_graph.rs`). The
//!   `Engine` and `calibrate` are `engine::calibration`, its events and
//!   errors `engine::event`, the front end's `FrontEnd` and its increments
//!   `engine::frontend::{front_end, increment}`. Its `engine::check` (a
//!   config issue and the checker that names its key) is a leaf every
//!   config section checks its keys with.
//! - `stage1`: the multi-position accelerometer calibration and its record
//!   store (its command-line side is `cli::stage1`). Rule: pure but for the
//!   record store.
//! - `noise`: Allan variance of still stretches and the IEEE 952 noise
//!   terms (docs/noise.md; `station noise`). Rule: pure, like the engine.
//! - `verify`: the navigation acceptance test: alignment and free-inertial
//!   navigation of a static capture with the compensation file applied
//!   (docs/verify.md; `station verify`). Rule: pure, like the engine.
//! - `report`: the certificate (HTML, Markdown, plots) and the unit's
//!   history. Rule: it renders a result it is given; it opens no store.
//! - `export`: the files that leave the station (result JSON, CSV, the
//!   compensation file, docs/compensation.md). Rule: a compensation file
//!   from a failed or degraded result only with `--force`, marked as such.
//! - `svg`: what the figures share (document, axes, legend, ticks,
//!   colours). Rule: a leaf: it imports nothing from the crate.
//! - `store`: the run history (SQLite, or the shared PostgreSQL store with
//!   its local queue; docs/store.md) and the one-station lock; `store::types`
//!   the rows, errors and traits both back ends share, `store::open` the
//!   choice between them. Rule: the schema and its migrations live here
//!   alone.
//! - `config`: station.toml (docs/icd.md section 4): it assembles the
//!   sections, whose types live beside their owners in leaf modules
//!   (`engine::config`, `table`, `path`, `stage1::config`, `report::config`,
//!   `web::config`, `noise::config`, `verify::config`), and owns the rest.
//!   Rule: checked whole at load (`Config::check`), each issue naming its
//!   key; no section type imports `config`, so nothing imports it back.
//! - `table`: `[table]`, the rate table and the IMU's mount on it, and its
//!   geometry. Rule: a leaf of the config.
//! - `text`: outside text made safe for a terminal (`printable`). Rule: a
//!   leaf.
//! - `result`: the result file (docs/icd.md section 5) and the rule for a
//!   unit's serial number and model, wherever they enter.
//! - `simrun`: the simulated station's offline runs and its mock devices'
//!   settings (`station sim`). Rule: the config-to-simulator mapping
//!   (site, nominal IMU) is written here once; the table's geometry is
//!   `TableConfig::geometry`.
//! - `logging`: tracing to the journal or the terminal.
//!
//! Drivers (serial, CAN, captures, the table client, the atomic file write)
//! and the simulator are in the `station-drivers` crate, behind small
//! traits.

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
pub mod table;
pub mod text;
pub mod verify;
pub mod web;

pub use station_drivers as drivers;
