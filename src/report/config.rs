//! `[spec]`: pass/fail limits for the certificate.
//!
//! Each parameter family has two limits: `max_abs`, the largest value the unit
//! may have and still be accepted (a unit outside it is out of its data sheet,
//! calibration or not), and `max_sigma`, the largest 1-sigma the calibration
//! may leave (a calibration that did not reach it has to be repeated). The
//! defaults suit a navigation-grade RLG unit on the default path.

use serde::{Deserialize, Serialize};

use crate::engine::check::Checker;

use super::params::{Group, Kind, Param};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limit {
    /// Largest accepted |value|, in the parameter's unit.
    pub max_abs: f64,
    /// Largest accepted 1-sigma, in the parameter's unit.
    pub max_sigma: f64,
}

impl Limit {
    pub const fn new(max_abs: f64, max_sigma: f64) -> Self {
        Self { max_abs, max_sigma }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpecConfig {
    pub gyro_bias_deg_h: Limit,
    pub gyro_scale_factor_ppm: Limit,
    pub gyro_misalignment_arcsec: Limit,
    /// Stage-2 accelerometer turn-on bias.
    pub accel_bias_m_s2: Limit,
    pub accel_stage1_bias_m_s2: Limit,
    pub accel_stage1_scale_factor_ppm: Limit,
    pub accel_stage1_misalignment_arcsec: Limit,
    /// The extended model's accelerometer families.
    pub accel_scale_factor_ppm: Limit,
    pub accel_misalignment_arcsec: Limit,
    pub accel_lever_arm_m: Limit,
    pub accel_time_delay_s: Limit,
}

impl Default for SpecConfig {
    fn default() -> Self {
        Self {
            // Turn-on bias up to 0.5 deg/h is a healthy nav-grade RLG; the
            // calibration must know it to 0.008 deg/h: the default 27-minute
            // path leaves about 0.0055 at 0.002 deg/sqrt(h) (ARW-bound; the
            // long preset about 0.0023), with margin.
            gyro_bias_deg_h: Limit::new(0.5, 0.008),
            gyro_scale_factor_ppm: Limit::new(500.0, 0.5),
            // 10 arcmin of mounting misalignment; known to 1 arcsec.
            gyro_misalignment_arcsec: Limit::new(600.0, 1.0),
            // About 200 ug; known to 5 ug.
            accel_bias_m_s2: Limit::new(2.0e-3, 5.0e-5),
            accel_stage1_bias_m_s2: Limit::new(2.0e-3, 5.0e-5),
            accel_stage1_scale_factor_ppm: Limit::new(1000.0, 10.0),
            accel_stage1_misalignment_arcsec: Limit::new(600.0, 5.0),
            // As stage 1's; the field goals are 3 ppm and 2 arcsec.
            accel_scale_factor_ppm: Limit::new(1000.0, 10.0),
            accel_misalignment_arcsec: Limit::new(600.0, 5.0),
            // Accelerometers within 10 cm of each other, known to 1 mm.
            accel_lever_arm_m: Limit::new(0.1, 1e-3),
            // Up to 5 ms late, known to 20 us.
            accel_time_delay_s: Limit::new(5e-3, 2e-5),
        }
    }
}

impl SpecConfig {
    pub fn check(&self, c: &mut Checker) {
        let all = [
            ("gyro_bias_deg_h", self.gyro_bias_deg_h, "deg/h"),
            ("gyro_scale_factor_ppm", self.gyro_scale_factor_ppm, "ppm"),
            ("gyro_misalignment_arcsec", self.gyro_misalignment_arcsec, "arcsec"),
            ("accel_bias_m_s2", self.accel_bias_m_s2, "m/s^2"),
            ("accel_stage1_bias_m_s2", self.accel_stage1_bias_m_s2, "m/s^2"),
            ("accel_stage1_scale_factor_ppm", self.accel_stage1_scale_factor_ppm, "ppm"),
            ("accel_stage1_misalignment_arcsec", self.accel_stage1_misalignment_arcsec, "arcsec"),
            ("accel_scale_factor_ppm", self.accel_scale_factor_ppm, "ppm"),
            ("accel_misalignment_arcsec", self.accel_misalignment_arcsec, "arcsec"),
            ("accel_lever_arm_m", self.accel_lever_arm_m, "m"),
            ("accel_time_delay_s", self.accel_time_delay_s, "s"),
        ];
        for (name, l, unit) in all {
            c.section(name, |c| {
                c.range("max_abs", l.max_abs, 0.0, 1e6, unit);
                c.range("max_sigma", l.max_sigma, 0.0, 1e6, unit);
            });
        }
    }

    /// The limit that applies to a parameter.
    pub fn limit(&self, group: Group, kind: Kind) -> Limit {
        match (group, kind) {
            (Group::Gyro, Kind::Bias) => self.gyro_bias_deg_h,
            (Group::Gyro, Kind::ScaleFactor) => self.gyro_scale_factor_ppm,
            (Group::Gyro, Kind::Misalignment) => self.gyro_misalignment_arcsec,
            (Group::Accel, Kind::Bias) => self.accel_bias_m_s2,
            (Group::Accel, Kind::ScaleFactor) => self.accel_scale_factor_ppm,
            (Group::Accel, Kind::Misalignment) => self.accel_misalignment_arcsec,
            (_, Kind::LeverArm) => self.accel_lever_arm_m,
            (_, Kind::TimeDelay) => self.accel_time_delay_s,
            (Group::AccelStage1, Kind::Bias) => self.accel_stage1_bias_m_s2,
            (Group::AccelStage1, Kind::ScaleFactor) => self.accel_stage1_scale_factor_ppm,
            (Group::AccelStage1, Kind::Misalignment) => self.accel_stage1_misalignment_arcsec,
        }
    }

    /// The verdict on one parameter. `observable == false` fails it: a
    /// number the path could not determine is not a calibration.
    pub fn verdict(&self, p: &Param, observable: bool) -> Verdict {
        let l = self.limit(p.group, p.kind);
        if !observable || !p.sigma.is_finite() || !p.value.is_finite() {
            Verdict::Unobservable
        } else if p.value.abs() > l.max_abs {
            Verdict::ValueOutOfSpec
        } else if p.sigma > l.max_sigma {
            Verdict::SigmaOutOfSpec
        } else {
            Verdict::Pass
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Pass,
    /// |value| > max_abs: the unit is out of its specification.
    ValueOutOfSpec,
    /// 1-sigma > max_sigma: the calibration is not accurate enough.
    SigmaOutOfSpec,
    /// The path left the parameter unobservable.
    Unobservable,
}

impl Verdict {
    pub fn passed(self) -> bool {
        self == Verdict::Pass
    }

    pub fn label(self) -> &'static str {
        match self {
            Verdict::Pass => "PASS",
            Verdict::ValueOutOfSpec => "FAIL (value)",
            Verdict::SigmaOutOfSpec => "FAIL (sigma)",
            Verdict::Unobservable => "FAIL (unobservable)",
        }
    }
}
