//! The simulated rate table: docs/icd.md section 6 (ACUTROL-style) in one place,
//! [`SimTable::handle_line`], driving the world's axes.
//!
//! Time is the IMU clock: the owner calls [`SimTable::set_time`] as the IMU
//! advances, and the IMU follows [`SimTable`] as a [`Motion`]. Every motion
//! is planned in closed form (segments of constant acceleration within the
//! limits), so the IMU sees a continuous angle and rate.
//!
//! Behaviour a host can rely on:
//! - `:DEM:POS` moves the short way to the target (taken modulo 360); a
//!   move of exactly 180 deg goes the positive way.
//! - A new demand while moving first ramps the rate to zero at the
//!   acceleration limit, then starts the new profile from rest.
//! - `:INTERLOCK:OPEN` and `:MODE:OFF` stop the axis at the acceleration
//!   limit; a fault brakes at twice that. A latched fault refuses
//!   `:INTERLOCK:CLOSE` until `:INTERLOCK:RESET`.
//! - Error codes: 10 unknown command, 11 bad argument, 12 fault latched,
//!   13 interlock not closed, 14 wrong mode, 15 out of limits, 16 no such axis.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::config::SimConfig;
use super::geometry::{short_way_deg, wrap_360, AxisMotion, TableGeometry};
use super::imu::{Motion, Pose};
use super::timeline::{Remount, TableKinematics};

/// The simulated table's hardware limits (what `:LIM:*` may set at most).
pub const MAX_RATE_DEG_S: f64 = 400.0;
pub const MAX_ACCEL_DEG_S2: f64 = 200.0;

/// A command the table refuses: its reply `ERR <code> <text>` (the code
/// first in the text; docs/icd.md section 6).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("10 unknown command '{0}'")]
    Unknown(String),
    #[error("11 empty command")]
    Empty,
    #[error("11 bad axis '{0}': 1 (inner) or 2 (outer)")]
    BadAxis(String),
    #[error("11 '{0}' is not a number")]
    NotANumber(String),
    /// The arguments' shape, e.g. `:DEM:POS <axis>,<value>`.
    #[error("11 expected {0}")]
    Expected(String),
    #[error("12 axis {axis} has a latched fault: :INTERLOCK:RESET it first")]
    LatchedFaultReset { axis: usize },
    #[error("12 axis {axis} has a latched fault")]
    LatchedFault { axis: usize },
    #[error("13 axis {axis} interlock is open: :INTERLOCK:CLOSE it first")]
    InterlockOpen { axis: usize },
    #[error("14 axis {axis} is not in {mode} mode ({command})")]
    WrongMode { axis: usize, mode: &'static str, command: &'static str },
    #[error("15 {value} is outside 0 < limit <= {max} {unit}")]
    LimitOutOfRange { value: f64, max: f64, unit: &'static str },
    #[error("16 no axis 1: this table has only the outer axis (2)")]
    NoInnerAxis,
}
/// In position: within this of the target and at rest.
pub const IN_POSITION_DEG: f64 = 0.001;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interlock {
    Open,
    Closed,
    Fault,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Off,
    Position,
    Rate,
}

#[derive(Debug, Clone)]
struct AxisState {
    interlock: Interlock,
    mode: Mode,
    rate_limit_deg_s: f64,
    accel_limit_deg_s2: f64,
    /// Motion segments from their start times; the last one persists.
    plan: Vec<(f64, AxisMotion)>,
    /// Position-mode target (unwrapped), when one is demanded.
    target_deg: Option<f64>,
    at_limit: bool,
    /// A fault scheduled (fault injection) at this time.
    fault_at_s: Option<f64>,
    /// The current move was made to stall short of its target.
    stalled: bool,
    /// The unwrapped angle when a host last read the position
    /// (`:READ:POS?`); `None` until one does, or once it stopped reading.
    read_deg: Option<f64>,
}

impl AxisState {
    fn new(rate: f64, acc: f64) -> Self {
        Self {
            interlock: Interlock::Open,
            mode: Mode::Off,
            rate_limit_deg_s: rate,
            accel_limit_deg_s2: acc,
            plan: vec![(f64::NEG_INFINITY, AxisMotion::Hold { deg: 0.0 })],
            target_deg: None,
            at_limit: false,
            fault_at_s: None,
            stalled: false,
            read_deg: None,
        }
    }

    fn eval(&self, t_s: f64) -> (f64, f64) {
        let i = self.plan.partition_point(|(t0, _)| *t0 <= t_s);
        self.plan[i.saturating_sub(1)].1.eval(t_s)
    }

    fn plan_end_s(&self) -> f64 {
        self.plan.last().map_or(f64::NEG_INFINITY, |(t0, m)| m.end_s().max(*t0))
    }

    /// Drop segments that lie wholly in the past (keeps the plan short).
    fn truncate_before(&mut self, t_s: f64) {
        let i = self.plan.partition_point(|(t0, _)| *t0 <= t_s);
        if i > 1 {
            self.plan.drain(..i - 1);
        }
    }

    /// Replace the future with: stop (ramp to zero), then `then`.
    /// Returns the time and angle at rest.
    fn stop_at(&mut self, t_s: f64) -> (f64, f64) {
        let a = self.accel_limit_deg_s2;
        self.stop_with(t_s, a)
    }

    fn stop_with(&mut self, t_s: f64, decel_deg_s2: f64) -> (f64, f64) {
        let (deg, rate) = self.eval(t_s);
        self.plan.retain(|(t0, _)| *t0 <= t_s);
        if rate == 0.0 {
            self.plan.push((t_s, AxisMotion::Hold { deg }));
            return (t_s, deg);
        }
        let m =
            AxisMotion::Rate { t0_s: t_s, deg0: deg, rate0_deg_s: rate, rate1_deg_s: 0.0, accel_deg_s2: decel_deg_s2 };
        let t_rest = m.end_s();
        let (deg_rest, _) = m.eval(t_rest);
        self.plan.push((t_s, m));
        self.plan.push((t_rest, AxisMotion::Hold { deg: deg_rest }));
        (t_rest, deg_rest)
    }
}

/// The simulated table: state, limits, plans, and the command dialect.
#[derive(Debug, Clone)]
pub struct SimTable {
    kin: TableKinematics,
    c0: Matrix3<f64>,
    /// Index 0 = axis 1 (inner), 1 = axis 2 (outer).
    axes: [AxisState; 2],
    now_s: f64,
    moves: u32,
    fault_on_move: Option<u32>,
    stall_on_move: Option<u32>,
    ident: String,
    /// A hand re-mount on the table top (live mixed mode): the mount before
    /// it, and the re-mount in time; `c0` is the mount after it.
    remounting: Option<(Matrix3<f64>, Remount)>,
    reorient_s: f64,
}

impl SimTable {
    pub fn new(geometry: TableGeometry, cfg: &SimConfig) -> Self {
        let (r, a) = (geometry.rate_limit_deg_s, geometry.accel_limit_deg_s2);
        let axes_n = geometry.axes;
        let c0 = geometry.c0();
        Self {
            kin: TableKinematics::new(geometry, cfg),
            c0,
            axes: [AxisState::new(r, a), AxisState::new(r, a)],
            now_s: 0.0,
            moves: 0,
            fault_on_move: cfg.faults.table_fault_on_move,
            stall_on_move: cfg.faults.table_stall_on_move,
            remounting: None,
            reorient_s: cfg.operator.reorient_s,
            ident: format!("Station-Sim,SIM-{axes_n}AX,{},{}", cfg.table.serial, env!("CARGO_PKG_VERSION")),
        }
    }

    /// Advance the table's clock (the IMU time); latches scheduled faults.
    pub fn set_time(&mut self, t_s: f64) {
        self.now_s = self.now_s.max(t_s);
        for ax in &mut self.axes {
            if ax.fault_at_s.is_some_and(|t| t <= self.now_s) {
                ax.fault_at_s = None;
                ax.interlock = Interlock::Fault;
                ax.mode = Mode::Off;
                ax.target_deg = None;
            }
            ax.truncate_before(self.now_s - 1.0);
        }
    }

    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    /// The faster axis's rate now, deg/s (absolute).
    pub fn max_rate_deg_s(&self) -> f64 {
        self.axes.iter().map(|a| a.eval(self.now_s).1.abs()).fold(0.0, f64::max)
    }

    /// The most either axis will have turned at `t_s` since a host last
    /// read its position, deg (0 for an axis nobody reads). The world waits
    /// for the host's next read before this passes half a revolution: a
    /// host counts a multi-revolution turn from wrapped readings
    /// (docs/icd.md section 6), which a real table gives it every few
    /// tenths of a degree, and an accelerated simulation on a loaded machine
    /// would otherwise let the table run on between two of its reads.
    pub fn unread_turn_deg(&self, t_s: f64) -> f64 {
        self.axes.iter().filter_map(|a| a.read_deg.map(|r| (a.eval(t_s).0 - r).abs())).fold(0.0, f64::max)
    }

    /// The host stopped reading (gone, or not following this move): the
    /// world no longer waits for it, until it reads again.
    pub fn forget_reads(&mut self) {
        for ax in &mut self.axes {
            ax.read_deg = None;
        }
    }

    /// Unwrapped axis angles (inner, outer) at `t_s`, deg.
    pub fn angles_deg(&self, t_s: f64) -> (f64, f64) {
        (self.axes[0].eval(t_s).0, self.axes[1].eval(t_s).0)
    }

    /// `:STAT?` bits of an axis (0 inner, 1 outer) now.
    pub fn status_bits(&self, i: usize) -> u32 {
        let ax = &self.axes[i];
        let (deg, rate) = ax.eval(self.now_s);
        let complete = self.now_s >= ax.plan_end_s() && !ax.stalled;
        let in_pos = ax.mode == Mode::Position
            && rate == 0.0
            && ax.target_deg.is_some_and(|t| short_way_deg(deg, t).abs() < IN_POSITION_DEG);
        let mut bits = 0;
        bits |= u32::from(ax.interlock == Interlock::Closed);
        bits |= u32::from(in_pos) << 1;
        bits |= u32::from(complete) << 2;
        bits |= u32::from(rate != 0.0) << 3;
        bits |= u32::from(ax.interlock == Interlock::Fault) << 4;
        bits |= u32::from(ax.at_limit) << 5;
        bits
    }

    fn axis_index(&self, s: &str) -> Result<usize, CommandError> {
        let i = match s.trim() {
            "1" => 0,
            "2" => 1,
            other => return Err(CommandError::BadAxis(other.to_string())),
        };
        if i == 0 && self.kin.geometry.axes < 2 {
            return Err(CommandError::NoInnerAxis);
        }
        Ok(i)
    }

    /// One axis or `ALL` (for commands that change state).
    fn axis_sel(&self, s: &str) -> Result<Vec<usize>, CommandError> {
        if s.trim().eq_ignore_ascii_case("ALL") {
            Ok(if self.kin.geometry.axes < 2 { vec![1] } else { vec![0, 1] })
        } else {
            self.axis_index(s).map(|i| vec![i])
        }
    }

    /// One command line (CR LF or LF stripped or not), one reply line
    /// (without the line end): `OK`, `OK <data>` or `ERR <code> <text>`.
    pub fn handle_line(&mut self, line: &str) -> String {
        match self.dispatch(line.trim()) {
            Ok(None) => "OK".into(),
            Ok(Some(data)) => format!("OK {data}"),
            Err(e) => format!("ERR {e}"),
        }
    }

    fn dispatch(&mut self, line: &str) -> Result<Option<String>, CommandError> {
        let (word, args) = match line.split_once(char::is_whitespace) {
            Some((w, a)) => (w, a.trim()),
            None => (line, ""),
        };
        let word = word.to_ascii_uppercase();
        let now = self.now_s;
        let num = |s: &str| -> Result<f64, CommandError> {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| CommandError::NotANumber(s.trim().to_string()))
        };
        match word.as_str() {
            "*IDN?" => Ok(Some(self.ident.clone())),
            ":INTERLOCK:CLOSE" => {
                let sel = self.axis_sel(args)?;
                if let Some(&i) = sel.iter().find(|&&i| self.axes[i].interlock == Interlock::Fault) {
                    return Err(CommandError::LatchedFaultReset { axis: i + 1 });
                }
                for i in sel {
                    self.axes[i].interlock = Interlock::Closed;
                }
                Ok(None)
            }
            ":INTERLOCK:OPEN" => {
                for i in self.axis_sel(args)? {
                    let ax = &mut self.axes[i];
                    if ax.interlock == Interlock::Closed {
                        ax.interlock = Interlock::Open;
                    }
                    ax.mode = Mode::Off;
                    ax.target_deg = None;
                    ax.fault_at_s = None;
                    ax.stop_at(now);
                }
                Ok(None)
            }
            ":INTERLOCK:RESET" => {
                for i in self.axis_sel(args)? {
                    let ax = &mut self.axes[i];
                    if ax.interlock == Interlock::Fault {
                        ax.interlock = Interlock::Open;
                    }
                    ax.at_limit = false;
                    ax.stalled = false;
                }
                Ok(None)
            }
            ":INTERLOCK?" => {
                let i = self.axis_index(args)?;
                Ok(Some(
                    match self.axes[i].interlock {
                        Interlock::Open => "Open",
                        Interlock::Closed => "Closed",
                        Interlock::Fault => "Fault",
                    }
                    .into(),
                ))
            }
            ":MODE:POS" | ":MODE:RATE" | ":MODE:OFF" => {
                let mode = match word.as_str() {
                    ":MODE:POS" => Mode::Position,
                    ":MODE:RATE" => Mode::Rate,
                    _ => Mode::Off,
                };
                for i in self.axis_sel(args)? {
                    let ax = &mut self.axes[i];
                    if ax.mode != mode || mode == Mode::Off {
                        // A mode change stops the axis; position mode then holds there.
                        let (t_rest, deg_rest) = ax.stop_at(now);
                        ax.target_deg = (mode == Mode::Position).then_some(deg_rest);
                        ax.fault_at_s = None;
                        ax.stalled = false;
                        let _ = t_rest;
                    }
                    ax.mode = mode;
                }
                Ok(None)
            }
            ":LIM:RATE" | ":LIM:ACC" => {
                let parts: Vec<&str> = args.split(',').collect();
                if parts.len() != 3 || !parts[0].trim().eq_ignore_ascii_case("POS") {
                    return Err(CommandError::Expected(format!("{word} POS,<axis>,<value>")));
                }
                let i = self.axis_index(parts[1])?;
                let v = num(parts[2])?;
                let (max, unit) =
                    if word == ":LIM:RATE" { (MAX_RATE_DEG_S, "deg/s") } else { (MAX_ACCEL_DEG_S2, "deg/s^2") };
                if v <= 0.0 || v > max {
                    return Err(CommandError::LimitOutOfRange { value: v, max, unit });
                }
                if word == ":LIM:RATE" {
                    self.axes[i].rate_limit_deg_s = v;
                } else {
                    self.axes[i].accel_limit_deg_s2 = v;
                }
                Ok(None)
            }
            ":DEM:POS" | ":DEM:RATE" => {
                let (a, v) =
                    args.split_once(',').ok_or_else(|| CommandError::Expected(format!("{word} <axis>,<value>")))?;
                let i = self.axis_index(a)?;
                let v = num(v)?;
                let ax = &self.axes[i];
                if ax.interlock == Interlock::Fault {
                    return Err(CommandError::LatchedFault { axis: i + 1 });
                }
                if ax.interlock != Interlock::Closed {
                    return Err(CommandError::InterlockOpen { axis: i + 1 });
                }
                if word == ":DEM:POS" {
                    if ax.mode != Mode::Position {
                        return Err(CommandError::WrongMode { axis: i + 1, mode: "position", command: ":MODE:POS" });
                    }
                    self.demand_position(i, v);
                } else {
                    if ax.mode != Mode::Rate {
                        return Err(CommandError::WrongMode { axis: i + 1, mode: "rate", command: ":MODE:RATE" });
                    }
                    self.demand_rate(i, v);
                }
                Ok(None)
            }
            ":READ:POS?" => {
                let i = self.axis_index(args)?;
                let deg = self.axes[i].eval(now).0;
                self.axes[i].read_deg = Some(deg);
                Ok(Some(format!("{:.6}", wrap_360(deg))))
            }
            ":READ:RATE?" => {
                let i = self.axis_index(args)?;
                Ok(Some(format!("{:.6}", self.axes[i].eval(now).1)))
            }
            ":STAT?" => {
                let i = self.axis_index(args)?;
                Ok(Some(self.status_bits(i).to_string()))
            }
            "" => Err(CommandError::Empty),
            _ => Err(CommandError::Unknown(word.chars().take(40).collect())),
        }
    }

    /// Count a commanded move and apply the injected faults to it.
    fn next_move(&mut self) -> (bool, bool) {
        self.moves += 1;
        (self.fault_on_move == Some(self.moves), self.stall_on_move == Some(self.moves))
    }

    fn demand_position(&mut self, i: usize, target_deg: f64) {
        let now = self.now_s;
        let (fault, stall) = self.next_move();
        let ax = &mut self.axes[i];
        let (t0, deg0) = ax.stop_at(now);
        let delta = short_way_deg(deg0, wrap_360(target_deg));
        ax.target_deg = Some(deg0 + delta);
        ax.stalled = false;
        ax.at_limit = false;
        let travel = if stall {
            ax.stalled = true;
            // Stops short and never reaches position.
            delta - delta.signum() * (0.5 * delta.abs()).min(1.0)
        } else {
            delta
        };
        ax.plan.retain(|(t, _)| *t < t0);
        if travel != 0.0 {
            let m = AxisMotion::profiled(t0, deg0, travel, ax.rate_limit_deg_s, ax.accel_limit_deg_s2);
            ax.plan.push((t0, m));
            if fault {
                self.schedule_fault(i, t0 + 0.5 * (m.end_s() - t0));
            }
        } else {
            ax.plan.push((t0, AxisMotion::Hold { deg: deg0 }));
            if fault {
                self.schedule_fault(i, t0);
            }
        }
    }

    fn demand_rate(&mut self, i: usize, rate_deg_s: f64) {
        let now = self.now_s;
        let (fault, _) = if rate_deg_s != 0.0 { self.next_move() } else { (false, false) };
        let ax = &mut self.axes[i];
        let clipped = rate_deg_s.clamp(-MAX_RATE_DEG_S, MAX_RATE_DEG_S);
        ax.at_limit = clipped != rate_deg_s;
        let (deg, rate) = ax.eval(now);
        ax.plan.retain(|(t, _)| *t <= now);
        let m = AxisMotion::Rate {
            t0_s: now,
            deg0: deg,
            rate0_deg_s: rate,
            rate1_deg_s: clipped,
            accel_deg_s2: ax.accel_limit_deg_s2,
        };
        ax.plan.push((now, m));
        if fault {
            self.schedule_fault(i, m.end_s() + 2.0);
        }
    }

    /// At `t_s` the axis faults: its servo drops out and the brake stops it
    /// (at twice the acceleration limit).
    fn schedule_fault(&mut self, i: usize, t_s: f64) {
        let ax = &mut self.axes[i];
        ax.fault_at_s = Some(t_s);
        let brake = 2.0 * ax.accel_limit_deg_s2;
        ax.stop_with(t_s, brake);
        ax.stalled = true;
    }
}

impl SimTable {
    /// A hand re-mount with body face `up_b` up (and `inner_b` along the
    /// inner axis, or the default rule), starting at IMU time
    /// `t_s` (the axes at rest, as the station leaves them): the same mount
    /// rule as the offline [`super::timeline::TableTimelineBuilder::remount`].
    /// Returns the IMU time when the unit is down again.
    pub fn remount(&mut self, up_b: [f64; 3], inner_b: Option<[f64; 3]>, t_s: f64) -> f64 {
        let (i, o) = self.angles_deg(t_s);
        let c_before = self.pose(t_s).c_m_n;
        let c0 = self.kin.geometry.remounted(up_b, inner_b).c0();
        let c_after = self.kin.attitude(&c0, i, o);
        let t1 = t_s + self.reorient_s;
        let r = Remount {
            t0_s: t_s,
            t1_s: t1,
            q0: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_before)),
            q1: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_after)),
            lift_m: 0.0,
        };
        let before = std::mem::replace(&mut self.c0, c0);
        self.remounting = Some((before, r));
        t1
    }
}

impl Motion for SimTable {
    fn pose(&self, t_s: f64) -> Pose {
        let (i, o) = self.angles_deg(t_s);
        if let Some((before, r)) = &self.remounting {
            if t_s < r.t0_s {
                return Pose::still(self.kin.attitude(before, i, o));
            }
            if t_s < r.t1_s {
                return r.pose(t_s);
            }
        }
        Pose::still(self.kin.attitude(&self.c0, i, o))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> SimTable {
        SimTable::new(TableGeometry::default(), &SimConfig::default())
    }

    fn run_until_done(t: &mut SimTable, axis: &str) -> f64 {
        for _ in 0..100_000 {
            let now = t.now_s() + 0.01;
            t.set_time(now);
            let st: u32 = t.handle_line(&format!(":STAT? {axis}"))[3..].parse().unwrap();
            if st & 0b110 == 0b110 || st & 16 != 0 {
                return now;
            }
        }
        f64::INFINITY
    }

    #[test]
    fn profiled_moves_the_short_way_and_reports_status() {
        let mut t = table();
        assert!(t.handle_line("*IDN?").starts_with("OK Station-Sim,SIM-2AX,SIM0001"));
        assert!(t.handle_line(":DEM:POS 2,90").starts_with("ERR 13"));
        assert_eq!(t.handle_line(":INTERLOCK:CLOSE ALL"), "OK");
        assert!(t.handle_line(":DEM:POS 2,90").starts_with("ERR 14"));
        assert_eq!(t.handle_line(":mode:pos 2\r\n"), "OK");
        assert_eq!(t.handle_line(":LIM:RATE POS,2,20"), "OK");
        assert_eq!(t.handle_line(":LIM:ACC POS,2,10"), "OK");
        assert!(t.handle_line(":LIM:RATE POS,2,5000").starts_with("ERR 15"));
        assert_eq!(t.handle_line(":DEM:POS 2,270"), "OK"); // short way: -90
        t.set_time(0.5);
        let r: f64 = t.handle_line(":READ:RATE? 2")[3..].parse().unwrap();
        assert!((r + 5.0).abs() < 1e-9, "{r}");
        assert_eq!(t.handle_line(":STAT? 2"), "OK 9"); // closed + moving
        let done = run_until_done(&mut t, "2");
        // 90 deg at 20 deg/s, 10 deg/s^2: 2 s ramps + 2.5 s flat.
        assert!((done - 6.5).abs() < 0.011, "{done}");
        assert_eq!(t.handle_line(":READ:POS? 2"), "OK 270.000000");
        assert_eq!(t.handle_line(":STAT? 2"), "OK 7");
        // Exactly 180 goes the positive way.
        t.handle_line(":DEM:POS 2,90");
        t.set_time(t.now_s() + 1.0);
        let r: f64 = t.handle_line(":READ:RATE? 2")[3..].parse().unwrap();
        assert!(r > 0.0);
        run_until_done(&mut t, "2");
        assert_eq!(t.handle_line(":READ:POS? 2"), "OK 90.000000");
        assert!(t.handle_line(":FOO 1").starts_with("ERR 10"));
        assert!(t.handle_line(":STAT? 3").starts_with("ERR 11"));
        assert!(t.handle_line(":DEM:POS 2,abc").starts_with("ERR 11"));
    }

    #[test]
    fn rate_mode_ramps_and_mode_off_stops() {
        let mut t = table();
        t.handle_line(":INTERLOCK:CLOSE 1");
        t.handle_line(":MODE:RATE 1");
        t.handle_line(":LIM:ACC POS,1,20");
        assert_eq!(t.handle_line(":DEM:RATE 1,-30"), "OK");
        t.set_time(1.0);
        assert_eq!(t.handle_line(":READ:RATE? 1"), "OK -20.000000");
        t.set_time(11.5);
        assert_eq!(t.handle_line(":READ:RATE? 1"), "OK -30.000000");
        // -0.5*20*1.5^2 - 30*10 = -322.5 -> 37.5
        assert_eq!(t.handle_line(":READ:POS? 1"), "OK 37.500000");
        t.handle_line(":MODE:OFF ALL");
        t.set_time(13.0);
        assert_eq!(t.handle_line(":READ:RATE? 1"), "OK 0.000000");
        assert_eq!(t.status_bits(0) & 8, 0);
    }

    #[test]
    fn the_angle_turned_since_the_last_read_counts_from_each_read() {
        let mut t = table();
        t.handle_line(":INTERLOCK:CLOSE 1");
        t.handle_line(":MODE:RATE 1");
        t.handle_line(":LIM:ACC POS,1,20");
        assert_eq!(t.handle_line(":DEM:RATE 1,-30"), "OK");
        // Nobody has read axis 1 yet: nothing to wait for.
        assert_eq!(t.unread_turn_deg(10.0), 0.0);
        t.set_time(11.5);
        assert_eq!(t.handle_line(":READ:POS? 1"), "OK 37.500000");
        assert_eq!(t.unread_turn_deg(11.5), 0.0);
        // 2 s on at 30 deg/s, whatever the wrap.
        assert!((t.unread_turn_deg(13.5) - 60.0).abs() < 1e-9);
        assert!((t.unread_turn_deg(23.5) - 360.0).abs() < 1e-9);
        t.forget_reads();
        assert_eq!(t.unread_turn_deg(23.5), 0.0);
    }

    #[test]
    fn injected_fault_latches_mid_move_and_needs_reset() {
        let mut cfg = SimConfig::default();
        cfg.faults.table_fault_on_move = Some(1);
        let mut t = SimTable::new(TableGeometry::default(), &cfg);
        t.handle_line(":INTERLOCK:CLOSE 2");
        t.handle_line(":MODE:POS 2");
        t.handle_line(":DEM:POS 2,100");
        let end = run_until_done(&mut t, "2");
        assert!(end < 10.0);
        assert_eq!(t.handle_line(":INTERLOCK? 2"), "OK Fault");
        assert_ne!(t.status_bits(1) & 16, 0);
        let pos: f64 = t.handle_line(":READ:POS? 2")[3..].parse().unwrap();
        assert!(pos > 10.0 && pos < 90.0, "{pos}");
        assert!(t.handle_line(":INTERLOCK:CLOSE 2").starts_with("ERR 12"));
        assert_eq!(t.handle_line(":INTERLOCK:RESET 2"), "OK");
        assert_eq!(t.handle_line(":INTERLOCK:CLOSE 2"), "OK");
    }

    #[test]
    fn injected_stall_never_reaches_position() {
        let mut cfg = SimConfig::default();
        cfg.faults.table_stall_on_move = Some(2);
        let mut t = SimTable::new(TableGeometry::default(), &cfg);
        t.handle_line(":INTERLOCK:CLOSE ALL");
        t.handle_line(":MODE:POS ALL");
        t.handle_line(":DEM:POS 1,30");
        assert!(run_until_done(&mut t, "1").is_finite());
        t.handle_line(":DEM:POS 1,60");
        t.set_time(t.now_s() + 100.0);
        assert_eq!(t.status_bits(0) & 0b110, 0);
        assert_eq!(t.handle_line(":READ:POS? 1"), "OK 59.000000");
    }
}
