//! `[filter]`: the engine's tuning.

use serde::{Deserialize, Serialize};

use crate::config::Checker;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Navigation / filter rate after dither stripping and decimation.
    pub nav_rate_hz: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self { nav_rate_hz: 200.0 }
    }
}

impl FilterConfig {
    pub fn check(&self, c: &mut Checker) {
        c.range("nav_rate_hz", self.nav_rate_hz, 10.0, 1000.0, "Hz");
    }
}
