//! The calibration's own noise (`filter.noise`): ARW and VRW estimated from
//! the still dwells of a calibration capture (the same analysis as `station
//! noise`, point estimates only), recorded in the result as `run.noise`,
//! and, with `filter.noise = "measured"`, used as the filter's process noise
//! in place of the data sheet's `imu.arw_deg_rth` and `imu.vrw_ug_rthz`.
//!
//! The filter takes one ARW and one VRW: the largest axis of each triad, so
//! that no axis's sigma rests on a noise below its own. The data sheet is
//! called optimistic when that largest axis exceeds it by more than
//! [`OPTIMISTIC_RATIO`]: every sigma resting on it is then too small.

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::engine::NoiseSource;

/// Dwells shorter than this (or `noise.min_stretch_s`, if lower) are not
/// used, s; never below 10 x `noise.angle_average_s`.
pub const DWELL_MIN_STRETCH_S: f64 = 20.0;

/// Less still time than this in all usable dwells gives no measurement, s:
/// over a few short dwells the fit cannot tell the random walk from the
/// bounded angle noise (the 100 Hz golden captures, 22 and 37 s of dwell,
/// read 6-9 times the true ARW).
pub const DWELL_MIN_STILL_S: f64 = 300.0;

/// Measured over data sheet above which the certificate warns.
pub const OPTIMISTIC_RATIO: f64 = 1.2;

/// `run.noise` of a stage-2 result (docs/icd.md section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunNoise {
    /// What the filter's noise, and so every sigma, rests on.
    pub source: NoiseSource,
    /// `filter.noise` as configured (differs from `source` when the dwells
    /// could not give a measurement).
    pub requested: NoiseSource,
    pub datasheet_arw_deg_rth: f64,
    pub datasheet_vrw_ug_rthz: f64,
    /// Per axis, from the dwells; `null` when they gave none (`unavailable` says why).
    pub measured_arw_deg_rth: Option<[f64; 3]>,
    pub measured_vrw_ug_rthz: Option<[f64; 3]>,
    /// Still time analysed (each dwell less `noise.settle_s`; dwells under
    /// `noise.min_stretch_s` unused), s.
    pub still_s: f64,
    pub stretches: usize,
    pub unavailable: Option<String>,
    /// Largest measured axis over the data sheet.
    pub arw_ratio: Option<f64>,
    pub vrw_ratio: Option<f64>,
    /// Either ratio above [`OPTIMISTIC_RATIO`].
    pub datasheet_optimistic: bool,
}

impl RunNoise {
    /// The run's noise from its samples (a pass of the front-end over them).
    pub fn measure(cfg: &Config, samples: impl IntoIterator<Item = station_drivers::imu::Sample>) -> Self {
        let mut ncfg = cfg.clone();
        ncfg.noise.bootstrap_runs = 0;
        // A calibration path's dwells are short: take every one that holds
        // a few clusters of the averaged angle.
        ncfg.noise.min_stretch_s =
            cfg.noise.min_stretch_s.min(DWELL_MIN_STRETCH_S.max(10.0 * cfg.noise.angle_average_s));
        let analysis = super::analysis::analyse_samples(&ncfg, samples);
        let (ds_arw, ds_vrw) = (cfg.imu.arw_deg_rth, cfg.imu.vrw_ug_rthz);
        let mut n = Self {
            source: NoiseSource::Datasheet,
            requested: cfg.filter.noise,
            datasheet_arw_deg_rth: ds_arw,
            datasheet_vrw_ug_rthz: ds_vrw,
            measured_arw_deg_rth: None,
            measured_vrw_ug_rthz: None,
            still_s: 0.0,
            stretches: 0,
            unavailable: None,
            arw_ratio: None,
            vrw_ratio: None,
            datasheet_optimistic: false,
        };
        let a = match analysis {
            Ok(a) => a,
            Err(e) => {
                n.unavailable = Some(e.to_string());
                return n;
            }
        };
        n.still_s = a.still_s;
        n.stretches = a.stretches.len();
        if a.still_s < DWELL_MIN_STILL_S {
            n.unavailable = Some(format!(
                "only {:.0} s of still dwells of at least {:.0} s (at least {DWELL_MIN_STILL_S:.0} s needed)",
                a.still_s, ncfg.noise.min_stretch_s
            ));
            return n;
        }
        let (arw, vrw) = (a.arw_deg_rth().value, a.vrw_ug_rthz().value);
        let usable = |v: &[f64; 3]| v.iter().all(|x| super::fit::is_positive(*x) && x.is_finite());
        if !usable(&arw) || !usable(&vrw) {
            n.unavailable = Some("the dwells did not show the random walk on every axis".into());
            return n;
        }
        let max = |v: &[f64; 3]| v.iter().cloned().fold(0.0f64, f64::max);
        n.measured_arw_deg_rth = Some(arw);
        n.measured_vrw_ug_rthz = Some(vrw);
        n.arw_ratio = Some(max(&arw) / ds_arw);
        n.vrw_ratio = Some(max(&vrw) / ds_vrw);
        n.datasheet_optimistic =
            n.arw_ratio.is_some_and(|r| r > OPTIMISTIC_RATIO) || n.vrw_ratio.is_some_and(|r| r > OPTIMISTIC_RATIO);
        if cfg.filter.noise == NoiseSource::Measured {
            n.source = NoiseSource::Measured;
        }
        n
    }

    /// `cfg` with the filter's noise this record says it rests on.
    pub fn apply(&self, cfg: &Config) -> Config {
        let mut c = cfg.clone();
        if self.source == NoiseSource::Measured {
            let max = |v: &[f64; 3]| v.iter().cloned().fold(0.0f64, f64::max);
            if let (Some(a), Some(v)) = (&self.measured_arw_deg_rth, &self.measured_vrw_ug_rthz) {
                c.imu.arw_deg_rth = max(a);
                c.imu.vrw_ug_rthz = max(v);
            }
        }
        c
    }

    /// `run.noise` of a result, when it has one.
    pub fn of_result(r: &crate::result::CalibrationResult) -> Option<Self> {
        r.run.get("noise").and_then(|v| serde_json::from_value(v.clone()).ok())
    }

    /// One sentence for the certificate: what the sigmas rest on and, when
    /// the data sheet is optimistic, the warning.
    pub fn statement(&self) -> (String, Option<String>) {
        let on = match self.source {
            NoiseSource::Datasheet => format!(
                "The sigmas rest on the data sheet's noise: ARW {} deg/sqrt(h), VRW {} ug/sqrt(Hz) (filter.noise = \"datasheet\").",
                self.datasheet_arw_deg_rth, self.datasheet_vrw_ug_rthz
            ),
            NoiseSource::Measured => {
                let max = |v: &Option<[f64; 3]>| v.map_or(f64::NAN, |v| v.iter().cloned().fold(0.0f64, f64::max));
                format!(
                    "The sigmas rest on the noise measured in this run's dwells: ARW {:.4} deg/sqrt(h), VRW {:.2} ug/sqrt(Hz), the largest axis of each (filter.noise = \"measured\").",
                    max(&self.measured_arw_deg_rth),
                    max(&self.measured_vrw_ug_rthz)
                )
            }
        };
        let on = match (&self.measured_arw_deg_rth, &self.measured_vrw_ug_rthz) {
            (Some(a), Some(v)) => format!(
                "{on} Measured in {} dwell(s), {:.0} s still (x, y, z): ARW {:.4} {:.4} {:.4} deg/sqrt(h), VRW {:.2} {:.2} {:.2} ug/sqrt(Hz).",
                self.stretches, self.still_s, a[0], a[1], a[2], v[0], v[1], v[2]
            ),
            _ => on,
        };
        let on = match (&self.unavailable, self.requested) {
            (Some(why), NoiseSource::Measured) => {
                format!("{on} filter.noise = \"measured\" was asked for, but the dwells gave no measurement: {why}.")
            }
            _ => on,
        };
        let shows = format!(
            "this run's dwells show {:.0} % of its ARW and {:.0} % of its VRW (largest axis)",
            100.0 * self.arw_ratio.unwrap_or(f64::NAN),
            100.0 * self.vrw_ratio.unwrap_or(f64::NAN)
        );
        let warning = self.datasheet_optimistic.then(|| match self.source {
            NoiseSource::Datasheet => format!(
                "WARNING: the data sheet is optimistic: {shows}; the sigmas, resting on the data sheet, are too small. Set imu.arw_deg_rth / imu.vrw_ug_rthz to the measured values, or filter.noise = \"measured\"."
            ),
            NoiseSource::Measured => {
                format!("The data sheet is optimistic: {shows}; the sigmas rest on the measured noise instead.")
            }
        });
        (on, warning)
    }
}
