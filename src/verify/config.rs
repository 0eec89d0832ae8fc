//! `[verify]`: how `station verify` and `station run --stage verify` align,
//! navigate and predict. A leaf, for the config.

use serde::{Deserialize, Serialize};

use crate::engine::check::Checker;

/// Shortest navigation worth a drift rate, s.
pub const MIN_NAVIGATE_S: f64 = 300.0;

/// `[verify]`: how `station verify` aligns and predicts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyConfig {
    /// Unbroken stillness averaged for the alignment, s. The heading error
    /// the gyro noise leaves is ARW / sqrt(align_s) / (W cos L) and acts on
    /// the navigation like an east gyro bias of ARW / sqrt(align_s):
    /// 0.002 deg/sqrt(h) over 10 min is 0.005 deg/h, 0.3 nmi/h.
    pub align_s: f64,
    /// Monte Carlo runs behind the prediction.
    pub prediction_runs: u32,
    /// `station run --stage verify`: the static capture it records, s
    /// (alignment included): at least `align_s` + [`MIN_NAVIGATE_S`].
    pub duration_s: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self { align_s: 600.0, prediction_runs: 200, duration_s: 1800.0 }
    }
}

impl VerifyConfig {
    pub fn check(&self, c: &mut Checker) {
        c.range("align_s", self.align_s, 30.0, 7200.0, "s");
        c.range("prediction_runs", self.prediction_runs as f64, 20.0, 10_000.0, "runs");
        c.range("duration_s", self.duration_s, 30.0 + MIN_NAVIGATE_S, 86_400.0, "s");
        let need_s = self.align_s + MIN_NAVIGATE_S;
        if self.duration_s.is_finite() && self.align_s.is_finite() && self.duration_s < need_s {
            c.fail(
                "duration_s",
                format!(
                    "{} s leaves too little navigation: the recording is verify.align_s ({} s) of alignment plus at \
                     least {MIN_NAVIGATE_S:.0} s of navigation, so set verify.duration_s to {need_s} s or more (or lower verify.align_s)",
                    self.duration_s, self.align_s
                ),
            );
        }
    }
}
