//! The rate-table client (docs/icd.md section 6).
//!
//! Three layers, each replaceable on its own:
//! - [`transport`]: one command line out, one reply line back, over TCP, a
//!   serial line, or an in-memory mock for tests ([`LineTransport`]).
//! - [`acutrol`]: the ACUTROL-style dialect, the only file that knows the
//!   command words ([`Dialect`]); another controller is one more file.
//! - [`client`]: what a calibration needs ([`TableClient`]): identify,
//!   interlocks, limits, profiled moves, constant-rate turns, completion by
//!   polling status, a timeout on every move, and `:MODE:OFF ALL` on any
//!   fault, lost connection, abort or shutdown.

pub mod acutrol;
mod axis;
pub mod client;
mod dialect;
mod error;
pub mod transport;

pub use acutrol::Acutrol;
pub use axis::{Axis, AxisSel, AxisStatus, Interlock, Mode};
pub use client::{ClientOptions, MoveReport, TableClient};
pub use dialect::{Command, Dialect, Reply};
pub use error::TableError;
pub use transport::{LineTransport, MockLink, StreamLink};
