//! What the client says to a controller and hears back, controller-neutral,
//! and the [`Dialect`] that spells it for one family.

use super::axis::{Axis, AxisSel, AxisStatus, Interlock, Mode};
use super::error::TableError;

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
