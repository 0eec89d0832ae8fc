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
pub mod client;
mod error;
pub mod transport;

pub use acutrol::Acutrol;
pub use client::{ClientOptions, MoveReport, TableClient};
pub use error::TableError;
pub use transport::{LineTransport, MockLink, StreamLink};

use std::fmt;

/// A table axis. `Inner` is 1, `Outer` is 2 (docs/icd.md section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    Inner,
    Outer,
}

impl Axis {
    pub fn number(self) -> u8 {
        match self {
            Axis::Inner => 1,
            Axis::Outer => 2,
        }
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Axis::Inner => write!(f, "inner (1)"),
            Axis::Outer => write!(f, "outer (2)"),
        }
    }
}

/// One axis, or all of them (for commands that change state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisSel {
    One(Axis),
    All,
}

impl From<Axis> for AxisSel {
    fn from(a: Axis) -> Self {
        AxisSel::One(a)
    }
}

/// Interlock state (`:INTERLOCK?`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interlock {
    Closed,
    Open,
    Fault,
}

/// Servo mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Position,
    Rate,
    Off,
}

/// The `:STAT?` bit field, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AxisStatus {
    pub raw: u32,
    pub interlock_closed: bool,
    pub in_position: bool,
    pub profile_complete: bool,
    pub moving: bool,
    pub fault: bool,
    pub at_limit: bool,
}

impl AxisStatus {
    /// A profiled move is done.
    pub fn move_done(&self) -> bool {
        self.profile_complete && self.in_position
    }
}

/// A controller-neutral command; a [`Dialect`] spells it.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Identify,
    InterlockClose(AxisSel),
    InterlockOpen(AxisSel),
    InterlockReset(AxisSel),
    InterlockQuery(Axis),
    SetMode(AxisSel, Mode),
    RateLimit(Axis, f64),
    AccelLimit(Axis, f64),
    DemandPosition(Axis, f64),
    DemandRate(Axis, f64),
    ReadPosition(Axis),
    ReadRate(Axis),
    Status(Axis),
}

/// A decoded reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Ok,
    Ident(String),
    Interlock(Interlock),
    Degrees(f64),
    DegreesPerSecond(f64),
    Status(AxisStatus),
}

/// How one controller family spells commands and replies.
pub trait Dialect: Send + Sync {
    /// For messages: "ACUTROL-style (ICD 6)".
    fn name(&self) -> &'static str;
    /// The command line, without its line ending.
    fn encode(&self, cmd: &Command) -> String;
    /// The reply to `cmd`, or the controller's refusal as a [`TableError`].
    fn decode(&self, cmd: &Command, line: &str) -> Result<Reply, TableError>;
}
