//! The world the simulated IMU and table share, and the knock fault.

use std::sync::{Mutex, MutexGuard};

use crate::sim::faults::FaultInjector;
use crate::sim::imu::{Motion, Pose, SimImu};
use crate::sim::table::SimTable;
use crate::sim::timeline::OperatorTimelineBuilder;
use crate::sim::world::{exp_so3, ARCSEC_RAD};
use nalgebra::Vector3;

pub(super) enum Mover {
    Table(Box<SimTable>),
    Operator(Box<OperatorTimelineBuilder>),
}

pub(super) struct World {
    pub(super) imu: SimImu,
    pub(super) mover: Mover,
    pub(super) faults: FaultInjector,
    pub(super) knock: Knock,
    pub(super) sent_samples: u64,
    pub(super) unread_samples: u64,
    pub(super) lost_while_gone: u64,
}

/// The injected knock (`sim.faults.knock_on_move`): which position demands
/// are followed by one, and the knocks in time.
#[derive(Debug, Default)]
pub(super) struct Knock {
    pub(super) first: Option<u32>,
    pub(super) count: u32,
    pub(super) demands: u32,
    /// The axis (0 inner, 1 outer) whose position, read back once it is in
    /// position, starts the next knock.
    pub(super) armed: Option<usize>,
    /// The knocks: start and (once the next demand came) end, IMU s.
    pub(super) spans: Vec<(f64, f64)>,
}

/// A knock starts this long after the station read back the position
/// (in position: the station is about to dwell), and rocks the table top
/// until the next position demand (the re-command), by this much (peak,
/// about East) at this frequency.
pub(super) const KNOCK_DELAY_S: f64 = 20.0;
pub(super) const KNOCK_ARCSEC: f64 = 200.0;
pub(super) const KNOCK_HZ: f64 = 0.5;
/// The rocking grows to its full amplitude over this long.
pub(super) const KNOCK_RISE_S: f64 = 2.0;

impl Knock {
    pub(super) fn new(f: &crate::sim::config::SimFaultConfig) -> Self {
        Self { first: f.knock_on_move, count: f.knock_moves.unwrap_or(1), ..Default::default() }
    }

    /// A position demand for axis `i` was accepted at IMU time `t_s`: a
    /// knock under way stops (at its next zero crossing), one not yet begun
    /// is called off, and this demand may arm the next one. So two armed
    /// demands in a row (a re-measured position: inner, then outer) knock
    /// once: two knocks a second apart, half a period of the rocking, would
    /// cancel (the live stage-1 test saw a re-measured position pass).
    pub(super) fn on_demand(&mut self, i: usize, t_s: f64) {
        self.spans.retain(|&(t0, _)| t0 <= t_s);
        for (t0, t1) in &mut self.spans {
            if *t0 <= t_s && t1.is_infinite() {
                let half = 0.5 / KNOCK_HZ;
                *t1 = *t0 + ((t_s - *t0) / half).ceil() * half;
            }
        }
        self.demands += 1;
        if let Some(n) = self.first {
            if self.demands >= n && self.demands - n < self.count {
                self.armed = Some(i);
            }
        }
    }

    /// The position of axis `i` was read at `t_s`: a knock is due if that
    /// axis is armed and in position.
    pub(super) fn on_read(&mut self, i: usize, table: &SimTable, t_s: f64) {
        if self.armed == Some(i) && table.status_bits(i) & 0b110 == 0b110 {
            self.armed = None;
            self.spans.push((t_s + KNOCK_DELAY_S, f64::INFINITY));
        }
    }

    /// After a batch: forget knocks long over.
    pub(super) fn update(&mut self, t_s: f64) {
        self.spans.retain(|&(_, t1)| t1 > t_s - 1.0);
    }
}

/// The table's motion with the knocks on top (a rocking of the table top).
pub(super) struct Knocked<'a> {
    pub(super) table: &'a SimTable,
    pub(super) spans: &'a [(f64, f64)],
}

impl Motion for Knocked<'_> {
    fn pose(&self, t_s: f64) -> Pose {
        let mut p = self.table.pose(t_s);
        for &(t0, t1) in self.spans {
            let dt = t_s - t0;
            if dt > 0.0 && t_s < t1 {
                let env = (dt / KNOCK_RISE_S).min(1.0);
                let theta = KNOCK_ARCSEC * ARCSEC_RAD * env * (std::f64::consts::TAU * KNOCK_HZ * dt).sin();
                p.c_m_n = exp_so3(&Vector3::new(theta, 0.0, 0.0)) * p.c_m_n;
            }
        }
        p
    }
}

impl World {
    pub(super) fn table(&mut self) -> Option<&mut SimTable> {
        match &mut self.mover {
            Mover::Table(t) => Some(t.as_mut()),
            Mover::Operator(_) => None,
        }
    }
}

pub(super) fn lock(w: &Mutex<World>) -> MutexGuard<'_, World> {
    w.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::config::SimConfig;
    use crate::sim::geometry::TableGeometry;
    use nalgebra::Matrix3;

    fn table() -> SimTable {
        let mut t = SimTable::new(TableGeometry::default(), &SimConfig::default());
        for l in [":INTERLOCK:CLOSE ALL", ":MODE:POS ALL"] {
            assert_eq!(t.handle_line(l), "OK");
        }
        t
    }

    #[test]
    fn a_knock_follows_the_read_back_of_its_demand_and_stops_at_the_next_demand() {
        let faults = crate::sim::config::SimFaultConfig { knock_on_move: Some(2), ..Default::default() };
        let mut k = Knock::new(&faults);
        let mut t = table();
        // Demand 1: not armed; its read-back starts nothing.
        t.handle_line(":DEM:POS 1,0");
        k.on_demand(0, 0.0);
        k.on_read(0, &t, 0.0);
        assert!(k.spans.is_empty());
        // Demand 2 (outer, a zero move: in position at once) is armed; the
        // read-back in position starts a knock 20 s later.
        t.handle_line(":DEM:POS 2,0");
        k.on_demand(1, 1.0);
        k.on_read(1, &t, 1.5);
        assert_eq!(k.spans, vec![(21.5, f64::INFINITY)]);
        let still = t.pose(30.0).c_m_n;
        let rocked = Knocked { table: &t, spans: &k.spans }.pose(30.25).c_m_n;
        let angle_arcsec = (rocked * still.transpose() - Matrix3::identity()).norm() / ARCSEC_RAD / 2f64.sqrt();
        assert!(angle_arcsec > 100.0 && angle_arcsec <= KNOCK_ARCSEC + 1e-6, "{angle_arcsec}");
        // The next demand stops it at its next zero crossing; not re-armed (one knock).
        k.on_demand(0, 40.2);
        assert_eq!(k.spans, vec![(21.5, 40.5)]);
        assert_eq!(Knocked { table: &t, spans: &k.spans }.pose(42.0).c_m_n, t.pose(42.0).c_m_n);
        k.on_read(0, &t, 41.0);
        assert_eq!(k.spans.len(), 1);
    }

    /// Every demand armed (`knock_moves`), both zero moves read back in
    /// position a second apart (half a period of the rocking): one knock,
    /// from the second read-back, not two that cancel.
    #[test]
    fn two_armed_demands_in_a_row_knock_once() {
        let faults =
            crate::sim::config::SimFaultConfig { knock_on_move: Some(1), knock_moves: Some(10), ..Default::default() };
        let mut k = Knock::new(&faults);
        let mut t = table();
        t.handle_line(":DEM:POS 1,0");
        k.on_demand(0, 0.0);
        k.on_read(0, &t, 0.0);
        assert_eq!(k.spans, vec![(20.0, f64::INFINITY)]);
        t.handle_line(":DEM:POS 2,0");
        k.on_demand(1, 1.0);
        k.on_read(1, &t, 1.0);
        assert_eq!(k.spans, vec![(21.0, f64::INFINITY)]);
        let still = t.pose(30.0).c_m_n;
        let rocked = Knocked { table: &t, spans: &k.spans }.pose(30.5).c_m_n;
        let angle_arcsec = (rocked * still.transpose() - Matrix3::identity()).norm() / ARCSEC_RAD / 2f64.sqrt();
        assert!((angle_arcsec - KNOCK_ARCSEC).abs() < 1.0, "{angle_arcsec}");
    }
}
