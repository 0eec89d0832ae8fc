use std::time::Duration;

use super::axis::{Axis, AxisStatus};

/// What went wrong with the table, and what to do about it. Every error that
/// happens during motion is raised after the driver commanded `:MODE:OFF ALL`.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("cannot connect to the rate table at {target}: {source}; check table.address / table.device and that the controller is powered and in remote mode")]
    Connect { target: String, source: std::io::Error },
    #[error("lost the connection to the rate table ({reason}); the table was commanded off if it could still be reached; check the cable or network, then start the run again")]
    Lost { reason: String },
    #[error("the rate table did not answer `{command}` within {timeout:?}; check the link (table.address / table.device, 9600 8N1 on serial) and that the controller is in remote mode")]
    NoReply { command: String, timeout: Duration },
    #[error("the rate table refused `{command}`: ERR {code} {text}")]
    Refused { command: String, code: String, text: String },
    #[error("the rate table answered `{command}` with `{reply}`, which this driver does not understand; is this an docs/icd.md section 6 controller?")]
    BadReply { command: String, reply: String },
    #[error("rate table axis {axis} latched a fault (status {:#x}) during `{during}`; the table was stopped (:MODE:OFF ALL); clear the cause at the table, the next run resets the interlock", status.raw)]
    Fault { axis: Axis, status: AxisStatus, during: String },
    #[error("rate table axis {axis} interlock stays in Fault after :INTERLOCK:RESET; clear the fault at the controller (emergency stop, limit switch, drive) and try again")]
    InterlockFault { axis: Axis },
    #[error("rate table axis {axis}: `{during}` did not complete within {after_s:.1} s (profiled time plus table.move_timeout_margin_s); the table was stopped; check for an obstruction or a too-low limit")]
    Timeout { axis: Axis, during: String, after_s: f64 },
    #[error("rate table move aborted ({reason}); the table was stopped (:MODE:OFF ALL)")]
    Aborted { reason: String },
}

impl TableError {
    /// The link itself is gone (as opposed to the table refusing or faulting).
    pub fn is_link_error(&self) -> bool {
        matches!(self, TableError::Lost { .. } | TableError::NoReply { .. } | TableError::Connect { .. })
    }
}
