//! `[stage1]`: the multi-position test, as data.

use serde::{Deserialize, Serialize};

use crate::engine::check::{Checker, ConfigIssue};
use crate::path::{BodyAxis, PathConfig, Step};
use crate::table::TableConfig;

/// One table position of the multi-position test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage1PositionSpec {
    /// Re-mount before this position with this body face up at both table
    /// angles zero (absent: keep the current mount; the run starts on the
    /// table's own mount, `table.up_body_at_zero`). A two-axis table with a
    /// vertical outer axis can only point the body directions of one great
    /// circle up per mount, so covering all six faces takes one re-mount.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<BodyAxis>,
    pub inner_deg: f64,
    pub outer_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Stage1Config {
    /// Still time at each position.
    pub dwell_s: f64,
    /// The start of each dwell that is not averaged (the fixture settles).
    pub skip_s: f64,
    pub positions: Vec<Stage1PositionSpec>,
    /// Upper bound on the precise table's attitude error, 1-sigma per axis.
    /// The fit estimates the actual one from the residuals (up to this) and
    /// weights each accelerometer's reading by how much a tilt moves it (not
    /// at all when the axis is vertical).
    pub table_attitude_sigma_arcsec: f64,
    /// A position whose standardised residual exceeds this is an outlier.
    pub outlier_sigma: f64,
    /// A dwell that is still for less than this fraction was disturbed.
    pub min_still_fraction: f64,
    /// Stillness threshold on the specific-force change for stage 1 (rigid
    /// mount: far tighter than on absorbers).
    pub still_accel_change_m_s2: f64,
    /// A dwell whose 1-s means scatter more than this many times the data
    /// sheet's VRW predicts was disturbed (the unit moved in its fixture).
    pub max_scatter_ratio: f64,
    /// A live run re-commands and re-measures a bad position (the unit moved
    /// in the dwell, the table faulted or is out of position) up to this many
    /// times before it refuses stage 1 with the position named.
    pub max_remeasure: u32,
}

impl Default for Stage1Config {
    fn default() -> Self {
        Self {
            dwell_s: 60.0,
            skip_s: 1.0,
            positions: default_positions(),
            table_attitude_sigma_arcsec: 10.0,
            outlier_sigma: 5.0,
            min_still_fraction: 0.8,
            still_accel_change_m_s2: 0.002,
            max_scatter_ratio: 3.0,
            max_remeasure: 2,
        }
    }
}

/// 24 positions on the default two-axis table: on the table's own mount
/// (z up at zero, inner axis between x and y) the inner axis puts +z, -z
/// and the x-y diagonal up and down; after one re-mount with +y up (the inner
/// axis then along body z) it puts +y, -y, +x and -x up. Each at three
/// headings, so that the table's own attitude error averages out.
pub fn default_positions() -> Vec<Stage1PositionSpec> {
    let mut v = Vec::new();
    for up in [None, Some(BodyAxis::PlusY)] {
        for (h, outer) in [0.0, 120.0, 240.0].into_iter().enumerate() {
            for (i, inner) in [0.0, 90.0, 180.0, 270.0].into_iter().enumerate() {
                let first = h == 0 && i == 0;
                v.push(Stage1PositionSpec { up: if first { up } else { None }, inner_deg: inner, outer_deg: outer });
            }
        }
    }
    v
}

impl Stage1Config {
    pub fn check(&self, c: &mut Checker) {
        c.range("dwell_s", self.dwell_s, 5.0, 3600.0, "s");
        c.range("skip_s", self.skip_s, 0.0, 600.0, "s");
        if self.skip_s >= self.dwell_s * 0.5 {
            c.fail("skip_s", "must be less than half of dwell_s");
        }
        if self.positions.len() < 6 {
            c.fail("positions", format!("{} positions: the 12-parameter fit needs at least 6", self.positions.len()));
        }
        for (i, p) in self.positions.iter().enumerate() {
            c.section(&format!("positions[{i}]"), |c| {
                c.range("inner_deg", p.inner_deg, -360.0, 360.0, "deg");
                c.range("outer_deg", p.outer_deg, -360.0, 360.0, "deg");
            });
        }
        c.range("table_attitude_sigma_arcsec", self.table_attitude_sigma_arcsec, 0.0, 600.0, "arcsec");
        c.range("outlier_sigma", self.outlier_sigma, 2.0, 100.0, "sigma");
        c.range("min_still_fraction", self.min_still_fraction, 0.1, 1.0, "(fraction)");
        c.range("still_accel_change_m_s2", self.still_accel_change_m_s2, 1e-4, 1.0, "m/s^2");
        c.range("max_scatter_ratio", self.max_scatter_ratio, 1.2, 100.0, "(ratio)");
        c.range("max_remeasure", self.max_remeasure as f64, 0.0, 10.0, "(re-measurements per position)");
    }

    /// The stage-1 path as a table path: one step per position (re-mount if
    /// asked, move both axes, dwell), no turns. The executor, the simulator
    /// and the path checker all take it as they take the stage-2 path.
    pub fn path(&self) -> PathConfig {
        let steps = self
            .positions
            .iter()
            .enumerate()
            .map(|(i, p)| Step {
                name: position_label(i, p),
                inner_deg: Some(p.inner_deg),
                outer_deg: Some(p.outer_deg),
                up: p.up,
                inner_axis: None,
                mark_axis: None,
                settle_s: self.dwell_s,
                turns: Vec::new(),
            })
            .collect();
        PathConfig { name: "stage 1: accelerometer multi-position".into(), align_s: 10.0, steps }
    }

    /// Range problems of the path on this table (e.g. a one-axis table).
    pub fn check_path(&self, table: &TableConfig) -> Vec<ConfigIssue> {
        let mut c = Checker::new();
        c.section("stage1", |c| self.path().check(c, table));
        c.issues
    }
}

pub fn position_label(i: usize, p: &Stage1PositionSpec) -> String {
    let up = p.up.map(|u| format!(" (re-mount {} up)", u.name())).unwrap_or_default();
    format!("P{:02}: inner {} outer {}{up}", i + 1, p.inner_deg, p.outer_deg)
}
