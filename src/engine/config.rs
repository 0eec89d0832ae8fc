//! `[filter]`: the engine's tuning.

use serde::{Deserialize, Serialize};

use crate::config::Checker;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Navigation / filter rate after dither stripping and decimation.
    /// Must divide `imu.sample_rate_hz` by an integer.
    pub nav_rate_hz: f64,
    /// Dither-stripping FIR: the band passed flat (motion lives far below).
    pub fir_passband_hz: f64,
    /// Dither-stripping FIR: rejection starts here and holds up to Nyquist.
    /// RLG dither is 300-600 Hz; the filter does not need the exact frequencies.
    pub fir_stopband_hz: f64,
    /// Design rejection of the FIR in the stopband (verified on the final
    /// integer taps when the front-end is built).
    pub fir_rejection_db: f64,
    /// Lost samples up to this many in a row are bridged (no motion change
    /// assumed); a longer gap makes the engine re-align.
    pub max_bridge_samples: u32,
    /// Stillness: sub-window over which mean rate and specific force are taken.
    pub still_subwindow_s: f64,
    /// Stillness: an increment is still only if every sub-window this far
    /// before and after it is quiet (the bounded look-ahead).
    pub still_margin_s: f64,
    /// Stillness: the mean angular rate of a quiet sub-window stays below this.
    /// Earth rate (0.004 deg/s) and absorber vibration are well below it.
    pub still_rate_deg_s: f64,
    /// Stillness: the mean specific force of a quiet sub-window differs from
    /// the previous sub-window's by less than this.
    pub still_accel_change_m_s2: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            nav_rate_hz: 200.0,
            fir_passband_hz: 60.0,
            fir_stopband_hz: 300.0,
            fir_rejection_db: 90.0,
            max_bridge_samples: 5,
            still_subwindow_s: 0.2,
            still_margin_s: 0.4,
            still_rate_deg_s: 0.05,
            still_accel_change_m_s2: 0.02,
        }
    }
}

impl FilterConfig {
    pub fn check(&self, c: &mut Checker) {
        c.range("nav_rate_hz", self.nav_rate_hz, 10.0, 1000.0, "Hz");
        c.range("fir_passband_hz", self.fir_passband_hz, 1.0, 1000.0, "Hz");
        c.range("fir_stopband_hz", self.fir_stopband_hz, 2.0, 2000.0, "Hz");
        if self.fir_stopband_hz <= self.fir_passband_hz {
            c.fail("fir_stopband_hz", "must be above fir_passband_hz");
        }
        c.range("fir_rejection_db", self.fir_rejection_db, 40.0, 150.0, "dB");
        c.range("max_bridge_samples", self.max_bridge_samples as f64, 0.0, 100.0, "samples");
        c.range("still_subwindow_s", self.still_subwindow_s, 0.02, 5.0, "s");
        c.range("still_margin_s", self.still_margin_s, 0.0, 10.0, "s");
        c.range("still_rate_deg_s", self.still_rate_deg_s, 0.005, 10.0, "deg/s");
        c.range("still_accel_change_m_s2", self.still_accel_change_m_s2, 1e-4, 10.0, "m/s^2");
    }
}
