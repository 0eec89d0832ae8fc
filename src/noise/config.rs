//! `[noise]`: how `station noise` reads a record. A leaf, for the config.

use serde::{Deserialize, Serialize};

use crate::engine::check::Checker;

/// `[noise]`: how `station noise` reads a record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Window the angle and velocity are averaged over before the Allan
    /// variance is taken, s: bounded angle noise (absorber vibration, pulse
    /// quantisation) shrinks with it, the random walks do not.
    pub angle_average_s: f64,
    /// Still stretches shorter than this are not used, s.
    pub min_stretch_s: f64,
    /// Dropped at the start of each still stretch (absorbers settling), s.
    pub settle_s: f64,
    /// Synthetic records behind each confidence interval.
    pub bootstrap_runs: u32,
    /// Two-sided level of the intervals.
    pub confidence: f64,
    /// The rate random walk is fitted only when the record's longest usable
    /// tau reaches this, s: below it, it cannot be told from bias instability.
    pub rrw_min_tau_s: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            angle_average_s: 1.0,
            min_stretch_s: 60.0,
            settle_s: 2.0,
            bootstrap_runs: 200,
            confidence: 0.95,
            rrw_min_tau_s: 3600.0,
        }
    }
}

impl NoiseConfig {
    pub fn check(&self, c: &mut Checker) {
        c.range("angle_average_s", self.angle_average_s, 0.05, 10.0, "s");
        c.range("min_stretch_s", self.min_stretch_s, 10.0, 86_400.0, "s");
        c.range("settle_s", self.settle_s, 0.0, 600.0, "s");
        c.range("bootstrap_runs", self.bootstrap_runs as f64, 20.0, 10_000.0, "runs");
        c.range("confidence", self.confidence, 0.5, 0.999, "(fraction)");
        c.range("rrw_min_tau_s", self.rrw_min_tau_s, 1.0, 1.0e6, "s");
        if self.min_stretch_s < 10.0 * self.angle_average_s {
            c.fail("min_stretch_s", "must be at least 10 times noise.angle_average_s (a stretch needs clusters)");
        }
    }
}
