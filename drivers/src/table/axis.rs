//! The table's axes and what the controller reports of one: which axis, its
//! interlock, its mode, its status word.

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
