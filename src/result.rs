//! The result file, `schema = "station.result/1"` (docs/icd.md section 5).
//!
//! The field names and units here are a public contract: outside tools parse
//! them. Add optional fields freely; never rename one without a new schema.

use serde::{Deserialize, Serialize};

pub const RESULT_SCHEMA: &str = "station.result/1";
/// Key of an estimate's `run` map holding the latest zero-velocity update's
/// velocity residual (ENU, m/s), when the filter made one since the last
/// estimate (the certificate's convergence plot reads it).
pub const RESIDUAL_KEY: &str = "velocity_residual_m_s";

/// The engine writes a parameter the path left unobservable as NaN, which
/// JSON spells `null`; reading the file back turns `null` into NaN again.
mod nullable {
    use serde::{Deserialize, Deserializer};

    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn f64x3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
        let v = <[Option<f64>; 3]>::deserialize(d)?;
        Ok(v.map(|x| x.unwrap_or(f64::NAN)))
    }
}

/// The six off-diagonal coefficients, `xy` = row x (the sensing axis),
/// column y (the rate or force axis it is sensitive to).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Misalignment {
    #[serde(deserialize_with = "nullable::f64")]
    pub xy: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub xz: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub yx: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub yz: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub zx: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub zy: f64,
}

impl Misalignment {
    pub const KEYS: [&'static str; 6] = ["xy", "xz", "yx", "yz", "zx", "zy"];

    /// In the order of [`Self::KEYS`] (also the filter's state order).
    pub fn to_array(&self) -> [f64; 6] {
        [self.xy, self.xz, self.yx, self.yz, self.zx, self.zy]
    }

    pub fn from_array(a: [f64; 6]) -> Self {
        Self { xy: a[0], xz: a[1], yx: a[2], yz: a[3], zx: a[4], zy: a[5] }
    }

    /// The 3x3 matrix with a zero diagonal: `m[(row, col)]`.
    pub fn to_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(0.0, self.xy, self.xz, self.yx, 0.0, self.yz, self.zx, self.zy, 0.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitIdent {
    pub model: String,
    pub serial_number: String,
}

/// The longest serial number or model name accepted.
pub const MAX_UNIT_NAME: usize = 64;

/// The one rule for a serial number, wherever it enters (config, `--serial`,
/// the control socket, stage 1): 1 to 64 of `A-Z a-z 0-9 . _ -`, not `.` or
/// `..`. It names files and directories, so nothing else is safe.
pub fn check_serial_number(serial: &str) -> Result<(), UnitNameError> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    if serial.is_empty()
        || serial.len() > MAX_UNIT_NAME
        || !serial.chars().all(ok_char)
        || serial == "."
        || serial == ".."
    {
        return Err(UnitNameError::SerialNumber(crate::text::printable(&truncated(serial)).into_owned()));
    }
    Ok(())
}

/// A unit's serial number or model refused: the name as it may be shown
/// (control characters escaped, cut at [`MAX_UNIT_NAME`]) and the rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnitNameError {
    #[error("serial number {0:?} is not 1 to {max} of A-Z a-z 0-9 . _ - (and not \".\" or \"..\")", max = MAX_UNIT_NAME)]
    SerialNumber(String),
    #[error("model {0:?} is not 1 to {max} printable characters", max = MAX_UNIT_NAME)]
    Model(String),
}

/// For the places that collect reasons as text (the config checker).
impl From<UnitNameError> for String {
    fn from(e: UnitNameError) -> String {
        e.to_string()
    }
}

/// A model name: 1 to 64 printable characters (it goes on the certificate).
pub fn check_model(model: &str) -> Result<(), UnitNameError> {
    if model.trim().is_empty() || model.chars().count() > MAX_UNIT_NAME || model.chars().any(char::is_control) {
        return Err(UnitNameError::Model(crate::text::printable(&truncated(model)).into_owned()));
    }
    Ok(())
}

fn truncated(s: &str) -> String {
    if s.chars().count() > MAX_UNIT_NAME {
        format!("{}...", s.chars().take(MAX_UNIT_NAME).collect::<String>())
    } else {
        s.to_string()
    }
}

impl UnitIdent {
    pub fn check(&self) -> Result<(), UnitNameError> {
        check_serial_number(&self.serial_number)?;
        check_model(&self.model)
    }
}

/// Gyro parameters in the paper's units: deg/h, ppm, arcsec.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GyroResult {
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_deg_h: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_sigma_deg_h: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_ppm: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_sigma_ppm: [f64; 3],
    pub misalignment_arcsec: Misalignment,
    pub misalignment_sigma_arcsec: Misalignment,
}

/// The accelerometers' lower-triangular misalignment (the body frame is
/// theirs: x accelerometer along x, y accelerometer in the x-y plane),
/// `yx` = row y (the sensing axis), column x.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LowerMisalignment {
    #[serde(deserialize_with = "nullable::f64")]
    pub yx: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub zx: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub zy: f64,
}

impl LowerMisalignment {
    pub const KEYS: [&'static str; 3] = ["yx", "zx", "zy"];

    pub fn to_array(&self) -> [f64; 3] {
        [self.yx, self.zx, self.zy]
    }

    pub fn from_array(a: [f64; 3]) -> Self {
        Self { yx: a[0], zx: a[1], zy: a[2] }
    }
}

/// The size effect: positions of the y and z accelerometers relative to the
/// x one, body axes, metres. A component the path left unobservable is NaN
/// (`null` in the file), never a number.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeverArms {
    #[serde(deserialize_with = "nullable::f64x3")]
    pub y: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub z: [f64; 3],
}

/// Stage-2 accelerometer turn-on bias; with `filter.model = "extended"`
/// also the scale factor, misalignment, size effect and delay (absent from
/// the file otherwise).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AccelResult {
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_m_s2: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_sigma_m_s2: [f64; 3],
    /// Its keys sit in `accel` itself (`accel.scale_factor_ppm`, ...).
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub extended: Option<AccelExtended>,
}

/// The extended model's accelerometer parameters (docs/icd.md section 5).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AccelExtended {
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_ppm: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_sigma_ppm: [f64; 3],
    pub misalignment_arcsec: LowerMisalignment,
    pub misalignment_sigma_arcsec: LowerMisalignment,
    pub lever_arms_m: LeverArms,
    pub lever_arms_sigma_m: LeverArms,
    #[serde(deserialize_with = "nullable::f64")]
    pub time_delay_s: f64,
    #[serde(deserialize_with = "nullable::f64")]
    pub time_delay_sigma_s: f64,
}

/// Stage-1 accelerometer parameters (multi-position test on the precise table).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AccelStage1Result {
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_m_s2: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub bias_sigma_m_s2: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_ppm: [f64; 3],
    #[serde(deserialize_with = "nullable::f64x3")]
    pub scale_factor_sigma_ppm: [f64; 3],
    pub misalignment_arcsec: Misalignment,
    pub misalignment_sigma_arcsec: Misalignment,
}

/// The whole result file. `gyro` and `accel` are the stage-2 result; a
/// stage-1 run carries `accel_stage1` and leaves the stage-2 blocks out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationResult {
    pub schema: String,
    pub imu: UnitIdent,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<GyroResult>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel: Option<AccelResult>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_stage1: Option<AccelStage1Result>,
    /// Everything else the station knows about the run: stage, path, counts,
    /// observability, degraded steps, which stage-1 parameters were applied.
    /// Free-form for now, but keep its keys stable once tools use them.
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    pub run: serde_json::Map<String, serde_json::Value>,
}

impl CalibrationResult {
    pub fn new(imu: UnitIdent) -> Self {
        Self {
            schema: RESULT_SCHEMA.to_string(),
            imu,
            gyro: None,
            accel: None,
            accel_stage1: None,
            run: serde_json::Map::new(),
        }
    }

    /// Pretty JSON with a trailing newline. Deterministic: same value, same bytes.
    pub fn to_json_pretty(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("result serializes");
        s.push('\n');
        s
    }
}

#[cfg(test)]
mod unit_name_tests {
    use super::*;

    #[test]
    fn one_rule_for_a_serial_number() {
        for good in ["SN0001", "a", "IMU-7.rev_b", &"9".repeat(64)] {
            assert!(check_serial_number(good).is_ok(), "{good}");
        }
        for bad in ["", ".", "..", "a/b", "SN 1", "SN\u{1b}[31m", "x\0", "é", &"9".repeat(65), "../etc"] {
            let e = check_serial_number(bad).unwrap_err();
            assert!(!e.to_string().chars().any(char::is_control), "{e:?}");
        }
        assert!(check_model("RLG-IMU Mk 2").is_ok());
        assert!(check_model("a\u{7}b").is_err() && check_model(" ").is_err() && check_model(&"m".repeat(65)).is_err());
    }
}
