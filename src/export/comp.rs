//! The compensation file (`station.comp/1`) for the unit's navigation
//! computer: per triad, the matrix `C` and bias `b` such that
//! `corrected = C * (measured - b)`. Plain text, one `key value...` per line,
//! `#` comments; SI units (rad/s, m/s^2, dimensionless). docs/compensation.md
//! describes it for the navigation computer's team.
//!
//! From the error model (ICD 5, docs/conventions.md):
//! - gyro: `w_meas = w + eps + (dK + M) w`, so `C = (I + dK + M)^-1`, `b = eps`;
//! - accel, stage 2 only: `f_meas = f + nabla`, so `C = I`, `b = nabla`;
//! - accel with stage 1 (`accel_stage1` in the result, applied before stage 2):
//!   `f_s1 = (I + K1)^-1 (f_meas - b1)` and `f_s1 = f + nabla`, where
//!   `K1 = dKa + Ma`; so `C = (I + K1)^-1`, `b = b1 + (I + K1) nabla`.

use nalgebra::{Matrix3, Vector3};

use crate::result::{CalibrationResult, Misalignment};

use super::ExportError;

pub const COMP_FORMAT: &str = "station.comp/1";

const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;
const DEG_H_RAD_S: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// One triad's compensation.
#[derive(Debug, Clone, PartialEq)]
pub struct Triad {
    /// Maps bias-corrected measured output to corrected output.
    pub matrix: Matrix3<f64>,
    /// Subtracted from the measured output first (rad/s or m/s^2).
    pub bias: Vector3<f64>,
    /// 1-sigma of `bias`.
    pub bias_sigma: Vector3<f64>,
}

impl Triad {
    /// `C * (measured - b)`: a rate (or force), or an increment over `dt`
    /// with `apply_increment`.
    pub fn apply(&self, measured: &Vector3<f64>) -> Vector3<f64> {
        self.matrix * (measured - self.bias)
    }

    /// For an angle or velocity increment measured over `dt_s`.
    pub fn apply_increment(&self, measured: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        self.matrix * (measured - self.bias * dt_s)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Compensation {
    pub model: String,
    pub serial_number: String,
    pub gyro: Option<Triad>,
    pub accel: Option<Triad>,
}

fn k_matrix(sf_ppm: &[f64; 3], mis_arcsec: &Misalignment) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::from(*sf_ppm)) * 1e-6 + mis_arcsec.to_matrix() * ARCSEC_RAD
}

fn invert(k: Matrix3<f64>, triad: &'static str) -> Result<Matrix3<f64>, ExportError> {
    (Matrix3::identity() + k).try_inverse().ok_or(ExportError::Singular { triad })
}

impl Compensation {
    pub fn from_result(r: &CalibrationResult) -> Result<Self, ExportError> {
        // A navigation computer must not load a guess: refuse, naming them.
        let missing: Vec<String> =
            crate::report::params::parameters(r).iter().filter(|p| !p.value.is_finite()).map(|p| p.symbol()).collect();
        if !missing.is_empty() {
            return Err(ExportError::Unobservable(missing.join(", ")));
        }
        // Loading only part of an extended-model result would leave the
        // accelerometers uncompensated without saying so.
        if r.accel.as_ref().is_some_and(|a| a.extended.is_some()) {
            return Err(ExportError::Extended);
        }
        let gyro = match &r.gyro {
            Some(g) => Some(Triad {
                matrix: invert(k_matrix(&g.scale_factor_ppm, &g.misalignment_arcsec), "gyro")?,
                bias: Vector3::from(g.bias_deg_h) * DEG_H_RAD_S,
                bias_sigma: Vector3::from(g.bias_sigma_deg_h) * DEG_H_RAD_S,
            }),
            None => None,
        };
        let accel = match (&r.accel, &r.accel_stage1) {
            (None, None) => None,
            (Some(a2), None) => Some(Triad {
                matrix: Matrix3::identity(),
                bias: Vector3::from(a2.bias_m_s2),
                bias_sigma: Vector3::from(a2.bias_sigma_m_s2),
            }),
            (a2, Some(a1)) => {
                let k1 = k_matrix(&a1.scale_factor_ppm, &a1.misalignment_arcsec);
                let (b2, s2) = match a2 {
                    Some(a2) => (Vector3::from(a2.bias_m_s2), Vector3::from(a2.bias_sigma_m_s2)),
                    None => (Vector3::zeros(), Vector3::zeros()),
                };
                let s1 = Vector3::from(a1.bias_sigma_m_s2);
                Some(Triad {
                    matrix: invert(k1, "accelerometer")?,
                    bias: Vector3::from(a1.bias_m_s2) + (Matrix3::identity() + k1) * b2,
                    // (I + K1) is within ppm of I: the stage-2 sigma carries over.
                    bias_sigma: s1.zip_map(&s2, |a, b| a.hypot(b)),
                })
            }
        };
        if gyro.is_none() && accel.is_none() {
            return Err(ExportError::Missing("gyro or accelerometer"));
        }
        Ok(Self { model: r.imu.model.clone(), serial_number: r.imu.serial_number.clone(), gyro, accel })
    }

    /// Parse a `station.comp/1` file.
    pub fn parse(text: &str) -> Result<Self, ExportError> {
        let mut format = None;
        let (mut model, mut serial) = (String::new(), String::new());
        let mut g = PartialTriad::default();
        let mut a = PartialTriad::default();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |reason: String| ExportError::Parse { line: i + 1, reason };
            let mut words = line.split_whitespace();
            let key = words.next().unwrap_or("");
            let rest: Vec<&str> = words.collect();
            let vec3 = |rest: &[&str]| -> Result<Vector3<f64>, ExportError> {
                if rest.len() != 3 {
                    return Err(err(format!("{key}: {} numbers, expected 3", rest.len())));
                }
                let mut v = Vector3::zeros();
                for (j, w) in rest.iter().enumerate() {
                    v[j] = w.parse().map_err(|_| err(format!("{key}: '{w}' is not a number")))?;
                }
                Ok(v)
            };
            match key {
                "format" => format = Some(rest.join(" ")),
                "model" => model = rest.join(" "),
                "serial_number" => serial = rest.join(" "),
                "source_schema" | "config_digest" => {}
                k => {
                    let (t, field) = match k.split_once('.') {
                        Some(("gyro", f)) => (&mut g, f),
                        Some(("accel", f)) => (&mut a, f),
                        _ => return Err(err(format!("unknown key '{k}'"))),
                    };
                    let v = vec3(&rest)?;
                    match field {
                        "bias_rad_s" | "bias_m_s2" => t.bias = Some(v),
                        "bias_sigma_rad_s" | "bias_sigma_m_s2" => t.sigma = Some(v),
                        "matrix_row_x" => t.rows[0] = Some(v),
                        "matrix_row_y" => t.rows[1] = Some(v),
                        "matrix_row_z" => t.rows[2] = Some(v),
                        _ => return Err(err(format!("unknown key '{k}'"))),
                    }
                }
            }
        }
        match format.as_deref() {
            Some(COMP_FORMAT) => {}
            Some(f) => {
                return Err(ExportError::Parse { line: 0, reason: format!("format '{f}', expected {COMP_FORMAT}") })
            }
            None => return Err(ExportError::Parse { line: 0, reason: format!("no 'format {COMP_FORMAT}' line") }),
        }
        Ok(Self { model, serial_number: serial, gyro: g.finish("gyro")?, accel: a.finish("accel")? })
    }

    /// The file text.
    pub fn to_text(&self, source: &CalibrationResult) -> String {
        let mut s = String::new();
        let mut line = |l: &str| {
            s.push_str(l);
            s.push('\n');
        };
        line(&format!("# IMU compensation for {} {}, written by station", self.model, self.serial_number));
        line("#");
        line("# Apply to each triad:  corrected = C * (measured - b)");
        line("#   C is the 3x3 matrix given by rows (matrix_row_x is the row that gives the");
        line("#   corrected x output), b the bias vector, both in the IMU body axes x, y, z");
        line("#   (the accelerometer triad's axes).");
        line("#   gyro:  angular rate in rad/s. For an angle increment over dt seconds:");
        line("#          dtheta_corr = C * (dtheta_meas - b * dt)   (rad)");
        line("#   accel: specific force in m/s^2. For a velocity increment over dt seconds:");
        line("#          dv_corr = C * (dv_meas - b * dt)           (m/s)");
        line("#   The matrices are dimensionless.");
        line("#");
        line("# Sign convention (docs/icd.md section 5, docs/conventions.md): the unit measures");
        line("#   w_meas = w + eps + (dK + M) w      so  C_gyro = (I + dK + M)^-1,  b_gyro = eps");
        line("#   dK = diag(scale factor errors), M = misalignments (zero diagonal, M_xy = row x, col y).");
        match (&source.accel, &source.accel_stage1) {
            (_, Some(_)) => {
                line("#   stage 1: f_meas = b1 + (I + dKa + Ma) f;  stage 2 (on stage-1 corrected output):");
                line("#   f_s1 = f + nabla.  So C_accel = (I + dKa + Ma)^-1,  b_accel = b1 + (I + dKa + Ma) nabla.");
            }
            _ => line("#   f_meas = f + nabla                 so  C_accel = I,  b_accel = nabla"),
        }
        line("# Lines: '#' starts a comment; otherwise 'key value...' separated by blanks.");
        line("# Numbers are decimal floating point (strtod reads them).");
        line("");
        line(&format!("format {COMP_FORMAT}"));
        line(&format!("model {}", self.model));
        line(&format!("serial_number {}", self.serial_number));
        line(&format!("source_schema {}", source.schema));
        if let Some(d) = source.run.get("config_digest").and_then(|v| v.as_str()) {
            line(&format!("config_digest {d}"));
        }
        let v3 = |v: &Vector3<f64>| format!("{:e} {:e} {:e}", v[0], v[1], v[2]);
        for (name, t, unit) in [("gyro", &self.gyro, "rad_s"), ("accel", &self.accel, "m_s2")] {
            if let Some(t) = t {
                line("");
                line(&format!("{name}.bias_{unit} {}", v3(&t.bias)));
                line(&format!("{name}.bias_sigma_{unit} {}", v3(&t.bias_sigma)));
                for (r, axis) in ["x", "y", "z"].iter().enumerate() {
                    line(&format!("{name}.matrix_row_{axis} {}", v3(&t.matrix.row(r).transpose())));
                }
            }
        }
        s
    }
}

#[derive(Default)]
struct PartialTriad {
    bias: Option<Vector3<f64>>,
    sigma: Option<Vector3<f64>>,
    rows: [Option<Vector3<f64>>; 3],
}

impl PartialTriad {
    fn finish(self, name: &str) -> Result<Option<Triad>, ExportError> {
        let any = self.bias.is_some() || self.sigma.is_some() || self.rows.iter().any(Option::is_some);
        if !any {
            return Ok(None);
        }
        let missing = |what: &str| ExportError::Parse { line: 0, reason: format!("{name}: no {what} line") };
        let bias = self.bias.ok_or_else(|| missing("bias"))?;
        let bias_sigma = self.sigma.ok_or_else(|| missing("bias_sigma"))?;
        let mut m = Matrix3::zeros();
        for (r, row) in self.rows.iter().enumerate() {
            let row = row.ok_or_else(|| missing(&format!("matrix_row_{}", ["x", "y", "z"][r])))?;
            m.set_row(r, &row.transpose());
        }
        Ok(Some(Triad { matrix: m, bias, bias_sigma }))
    }
}

/// The compensation file of a result.
pub fn compensation_file(r: &CalibrationResult) -> Result<String, ExportError> {
    Ok(Compensation::from_result(r)?.to_text(r))
}
