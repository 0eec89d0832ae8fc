//! The compensation file (`station.comp/1`, and `station.comp/2` for an
//! extended-model result) for the unit's navigation computer: per triad, the
//! matrix `C` and bias `b` such that `corrected = C * (measured - b)`; in /2
//! also the size effect and the accelerometer delay, which the navigation
//! computer subtracts from the corrected specific force. Plain text, one
//! `key value...` per line, `#` comments; SI units (rad/s, m/s^2, m, s,
//! dimensionless). docs/compensation.md describes it for the navigation
//! computer's team.
//!
//! From the error model (docs/icd.md section 5, docs/conventions.md):
//! - gyro: `w_meas = w + eps + (dK + M) w`, so `C = (I + dK + M)^-1`, `b = eps`;
//! - accel, stage 2 only: `f_meas = f + nabla`, so `C = I`, `b = nabla`;
//! - accel with stage 1 (`accel_stage1` in the result, applied before stage 2):
//!   `f_s1 = (I + K1)^-1 (f_meas - b1)` and `f_s1 = f + nabla`, where
//!   `K1 = dKa + Ma`; so `C = (I + K1)^-1`, `b = b1 + (I + K1) nabla`.
//! - accel, extended model (`filter.model = "extended"`): the navigation
//!   computes `f = A2^-1 f_s1 - nabla - size effect - tau w x f` with
//!   `A2 = I + dKa2 + Ma2` (lower triangular; `NavCore::compensate_with`),
//!   `f_s1` the stage-1 corrected output (the raw output without stage 1);
//!   so `C = (A1 A2)^-1`, `b = b1 + A1 A2 nabla` (`A1 = I + K1`, or I), and
//!   the kinematic terms (`AccelExtendedTerms`) after.

use nalgebra::{Matrix3, Vector3};

use crate::result::{CalibrationResult, Misalignment};

use super::error::ExportError;

pub const COMP_FORMAT: &str = "station.comp/1";
/// The format of a file from an extended-model result: /1's keys plus the
/// size effect and the delay (`AccelExtendedTerms`). A reader of /1 only
/// refuses it on its `format` line, as it must: it could not apply them.
pub const COMP_FORMAT_2: &str = "station.comp/2";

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

/// What `station.comp/2` adds for the accelerometers (extended model): the
/// size effect and the delay, subtracted from the triad-corrected specific
/// force `f = C (f_meas - b)`, and the 1-sigma of the scale factor and
/// misalignment folded into `C` (information only).
#[derive(Debug, Clone, PartialEq)]
pub struct AccelExtendedTerms {
    /// 1-sigma of the scale-factor errors in `C` (dimensionless).
    pub scale_factor_sigma: Vector3<f64>,
    /// 1-sigma of the misalignments `yx zx zy` in `C` (rad).
    pub misalignment_sigma_rad: Vector3<f64>,
    /// The y accelerometer's position relative to the x one (body axes, m).
    pub lever_arm_y_m: Vector3<f64>,
    pub lever_arm_y_sigma_m: Vector3<f64>,
    /// The z accelerometer's position relative to the x one (body axes, m).
    pub lever_arm_z_m: Vector3<f64>,
    pub lever_arm_z_sigma_m: Vector3<f64>,
    /// How late the accelerometer channel is relative to the gyros (s).
    pub time_delay_s: f64,
    pub time_delay_sigma_s: f64,
}

impl AccelExtendedTerms {
    /// What the size effect and the delay add to the specific force, body
    /// axes (m/s^2), given the triad-corrected force `f_m_s2`, the corrected
    /// rate `w_rad_s` and its derivative `w_dot_rad_s2`:
    /// `e_y = (A r_y)_y`, `e_z = (A r_z)_z` with `A = [w' x] + [w x]^2`
    /// (a point `r` on the body accelerates by `A r`), plus `tau w x f`
    /// (the force `tau` late on a base that does not translate:
    /// `f(t - tau) = f + tau w x f`).
    pub fn error_m_s2(
        &self,
        f_m_s2: &Vector3<f64>,
        w_rad_s: &Vector3<f64>,
        w_dot_rad_s2: &Vector3<f64>,
    ) -> Vector3<f64> {
        let a = w_dot_rad_s2.cross_matrix() + w_rad_s.cross_matrix() * w_rad_s.cross_matrix();
        let mut e = w_rad_s.cross(f_m_s2) * self.time_delay_s;
        e[1] += a.row(1).dot(&self.lever_arm_y_m.transpose());
        e[2] += a.row(2).dot(&self.lever_arm_z_m.transpose());
        e
    }

    /// The specific force at the x accelerometer (the navigation point),
    /// on time with the gyros: `f - error_m_s2(f, w, w')`.
    pub fn apply(&self, f_m_s2: &Vector3<f64>, w_rad_s: &Vector3<f64>, w_dot_rad_s2: &Vector3<f64>) -> Vector3<f64> {
        f_m_s2 - self.error_m_s2(f_m_s2, w_rad_s, w_dot_rad_s2)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Compensation {
    pub model: String,
    pub serial_number: String,
    pub gyro: Option<Triad>,
    pub accel: Option<Triad>,
    /// `station.comp/2` only (an extended-model result); `None` for /1.
    pub accel_extended: Option<AccelExtendedTerms>,
}

/// Applies a whole compensation file to a stream of increments at a fixed
/// rate, as a navigation computer would: the triads, then (station.comp/2)
/// the size effect and the delay, with the angular acceleration from the
/// second-order backward difference of the corrected rates (as the
/// station's own navigation does). One per unit and stream; `reset` after a
/// gap.
#[derive(Debug, Clone)]
pub struct IncrementCompensator<'a> {
    comp: &'a Compensation,
    prev_rates: [Option<Vector3<f64>>; 2],
}

impl<'a> IncrementCompensator<'a> {
    pub fn new(comp: &'a Compensation) -> Self {
        Self { comp, prev_rates: [None, None] }
    }

    pub fn reset(&mut self) {
        self.prev_rates = [None, None];
    }

    /// The corrected angle (rad) and velocity (m/s) increments over `dt_s`;
    /// a triad the file does not carry passes its increment through.
    pub fn apply(
        &mut self,
        dtheta_rad: &Vector3<f64>,
        dv_m_s: &Vector3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let dtheta = self.comp.gyro.as_ref().map_or(*dtheta_rad, |g| g.apply_increment(dtheta_rad, dt_s));
        let dv = self.comp.accel.as_ref().map_or(*dv_m_s, |a| a.apply_increment(dv_m_s, dt_s));
        let w = dtheta / dt_s;
        let w_dot = match self.prev_rates {
            [Some(p1), Some(p2)] => (3.0 * w - 4.0 * p1 + p2) / (2.0 * dt_s),
            [Some(p1), None] => (w - p1) / dt_s,
            _ => Vector3::zeros(),
        };
        self.prev_rates = [Some(w), self.prev_rates[0]];
        match &self.comp.accel_extended {
            Some(x) => (dtheta, x.apply(&(dv / dt_s), &w, &w_dot) * dt_s),
            None => (dtheta, dv),
        }
    }
}

fn k_matrix(sf_ppm: &[f64; 3], mis_arcsec: &Misalignment) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::from(*sf_ppm)) * 1e-6 + mis_arcsec.to_matrix() * ARCSEC_RAD
}

/// `yx zx zy` as the lower triangle of a zero-diagonal matrix.
fn lower_matrix(m: &[f64; 3]) -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 0.0, m[0], 0.0, 0.0, m[1], m[2], 0.0)
}

/// `(I + K)^-1`.
fn invert(k: Matrix3<f64>, triad: &'static str) -> Result<Matrix3<f64>, ExportError> {
    invert_full(Matrix3::identity() + k, triad)
}

fn invert_full(a: Matrix3<f64>, triad: &'static str) -> Result<Matrix3<f64>, ExportError> {
    a.try_inverse().ok_or(ExportError::Singular { triad })
}

impl Compensation {
    pub fn from_result(r: &CalibrationResult) -> Result<Self, ExportError> {
        // A navigation computer must not load a guess: refuse, naming them.
        let missing: Vec<String> =
            crate::report::params::parameters(r).iter().filter(|p| !p.value.is_finite()).map(|p| p.symbol()).collect();
        if !missing.is_empty() {
            return Err(ExportError::Unobservable(missing.join(", ")));
        }
        let gyro = match &r.gyro {
            Some(g) => Some(Triad {
                matrix: invert(k_matrix(&g.scale_factor_ppm, &g.misalignment_arcsec), "gyro")?,
                bias: Vector3::from(g.bias_deg_h) * DEG_H_RAD_S,
                bias_sigma: Vector3::from(g.bias_sigma_deg_h) * DEG_H_RAD_S,
            }),
            None => None,
        };
        let extended = r.accel.as_ref().and_then(|a| a.extended.as_ref());
        // The extended model's scale factor and misalignment (lower
        // triangular), on the stage-1 corrected output: A2 = I + dKa2 + Ma2.
        let k2 = extended.map_or_else(Matrix3::zeros, |x| {
            Matrix3::from_diagonal(&Vector3::from(x.scale_factor_ppm)) * 1e-6
                + lower_matrix(&x.misalignment_arcsec.to_array()) * ARCSEC_RAD
        });
        let accel = match (&r.accel, &r.accel_stage1) {
            (None, None) => None,
            (a2, a1) => {
                let k1 = a1
                    .as_ref()
                    .map_or_else(Matrix3::zeros, |a1| k_matrix(&a1.scale_factor_ppm, &a1.misalignment_arcsec));
                let (b2, s2) = match a2 {
                    Some(a2) => (Vector3::from(a2.bias_m_s2), Vector3::from(a2.bias_sigma_m_s2)),
                    None => (Vector3::zeros(), Vector3::zeros()),
                };
                let (b1, s1) = match a1 {
                    Some(a1) => (Vector3::from(a1.bias_m_s2), Vector3::from(a1.bias_sigma_m_s2)),
                    None => (Vector3::zeros(), Vector3::zeros()),
                };
                // A1 A2: stage 1 applied first (the front-end), then stage 2's.
                let a12 = (Matrix3::identity() + k1) * (Matrix3::identity() + k2);
                Some(Triad {
                    matrix: invert_full(a12, "accelerometer")?,
                    bias: b1 + a12 * b2,
                    // A1 A2 is within 1e-3 of I: the stage-2 sigma carries over.
                    bias_sigma: s1.zip_map(&s2, |a, b| a.hypot(b)),
                })
            }
        };
        if gyro.is_none() && accel.is_none() {
            return Err(ExportError::Missing("gyro or accelerometer"));
        }
        let accel_extended = extended.map(|x| AccelExtendedTerms {
            scale_factor_sigma: Vector3::from(x.scale_factor_sigma_ppm) * 1e-6,
            misalignment_sigma_rad: Vector3::from(x.misalignment_sigma_arcsec.to_array()) * ARCSEC_RAD,
            lever_arm_y_m: Vector3::from(x.lever_arms_m.y),
            lever_arm_y_sigma_m: Vector3::from(x.lever_arms_sigma_m.y),
            lever_arm_z_m: Vector3::from(x.lever_arms_m.z),
            lever_arm_z_sigma_m: Vector3::from(x.lever_arms_sigma_m.z),
            time_delay_s: x.time_delay_s,
            time_delay_sigma_s: x.time_delay_sigma_s,
        });
        Ok(Self { model: r.imu.model.clone(), serial_number: r.imu.serial_number.clone(), gyro, accel, accel_extended })
    }

    /// The format this compensation is written in.
    pub fn format(&self) -> &'static str {
        if self.accel_extended.is_some() {
            COMP_FORMAT_2
        } else {
            COMP_FORMAT
        }
    }

    /// Parse a `station.comp/1` or `station.comp/2` file.
    pub fn parse(text: &str) -> Result<Self, ExportError> {
        let mut format = None;
        let (mut model, mut serial) = (String::new(), String::new());
        let mut g = PartialTriad::default();
        let mut a = PartialTriad::default();
        let mut x = PartialExtended::default();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |reason: String| ExportError::Parse { line: i + 1, reason };
            let mut words = line.split_whitespace();
            let key = words.next().unwrap_or("");
            let rest: Vec<&str> = words.collect();
            let numbers = |rest: &[&str], n: usize| -> Result<Vec<f64>, ExportError> {
                if rest.len() != n {
                    return Err(err(format!("{key}: {} numbers, expected {n}", rest.len())));
                }
                rest.iter()
                    .map(|w| w.parse::<f64>().map_err(|_| err(format!("{key}: '{w}' is not a number"))))
                    .collect()
            };
            let vec3 = |rest: &[&str]| numbers(rest, 3).map(|v| Vector3::new(v[0], v[1], v[2]));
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
                    let is_accel = k.starts_with("accel.");
                    match field {
                        "bias_rad_s" | "bias_m_s2" => t.bias = Some(vec3(&rest)?),
                        "bias_sigma_rad_s" | "bias_sigma_m_s2" => t.sigma = Some(vec3(&rest)?),
                        "matrix_row_x" => t.rows[0] = Some(vec3(&rest)?),
                        "matrix_row_y" => t.rows[1] = Some(vec3(&rest)?),
                        "matrix_row_z" => t.rows[2] = Some(vec3(&rest)?),
                        "time_delay_s" if is_accel => x.delay = Some(numbers(&rest, 1)?[0]),
                        "time_delay_sigma_s" if is_accel => x.delay_sigma = Some(numbers(&rest, 1)?[0]),
                        f if is_accel && EXTENDED_VEC_KEYS.contains(&f) => {
                            let slot = EXTENDED_VEC_KEYS.iter().position(|e| *e == f).expect("listed");
                            x.vecs[slot] = Some(vec3(&rest)?);
                        }
                        _ => return Err(err(format!("unknown key '{k}'"))),
                    }
                    if is_accel && (field.starts_with("time_delay") || EXTENDED_VEC_KEYS.contains(&field)) {
                        x.first_line.get_or_insert(i + 1);
                    }
                }
            }
        }
        let accel_extended = match format.as_deref() {
            Some(COMP_FORMAT) => {
                if let Some(line) = x.first_line {
                    return Err(ExportError::Parse {
                        line,
                        reason: format!(
                            "the size-effect and delay keys belong to {COMP_FORMAT_2}, but the file says {COMP_FORMAT}: \
                             a reader of {COMP_FORMAT} would ignore them; write 'format {COMP_FORMAT_2}' or remove them"
                        ),
                    });
                }
                None
            }
            Some(COMP_FORMAT_2) => Some(x.finish()?),
            Some(f) => {
                return Err(ExportError::Parse {
                    line: 0,
                    reason: format!("format '{f}', expected {COMP_FORMAT} or {COMP_FORMAT_2}"),
                })
            }
            None => return Err(ExportError::Parse { line: 0, reason: format!("no 'format {COMP_FORMAT}' line") }),
        };
        let accel = a.finish("accel")?;
        if accel_extended.is_some() && accel.is_none() {
            return Err(ExportError::Parse {
                line: 0,
                reason: format!("{COMP_FORMAT_2} without the accel triad (accel.bias_m_s2, accel.matrix_row_*)"),
            });
        }
        Ok(Self { model, serial_number: serial, gyro: g.finish("gyro")?, accel, accel_extended })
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
        match (&self.accel_extended, &source.accel_stage1) {
            (None, Some(_)) => {
                line("#   stage 1: f_meas = b1 + (I + dKa + Ma) f;  stage 2 (on stage-1 corrected output):");
                line("#   f_s1 = f + nabla.  So C_accel = (I + dKa + Ma)^-1,  b_accel = b1 + (I + dKa + Ma) nabla.");
            }
            (None, None) => line("#   f_meas = f + nabla                 so  C_accel = I,  b_accel = nabla"),
            (Some(_), s1) => {
                if s1.is_some() {
                    line("#   stage 1: f_meas = b1 + A1 f_s1, A1 = I + dKa1 + Ma1; stage 2 on its output f_s1:");
                } else {
                    line("#   (no stage 1: A1 = I, b1 = 0, f_s1 = f_meas)");
                }
                line("#   f_s1 = A2 (f + nabla + e) with A2 = I + dKa + Ma, Ma lower triangular (yx zx zy:");
                line("#   the accelerometers define the body frame), so C_accel = (A1 A2)^-1,");
                line("#   b_accel = b1 + A1 A2 nabla, and e (size effect, delay) is subtracted after C:");
                line("#");
                line("# Then (station.comp/2) on the corrected force f_c = C_accel (f_meas - b_accel), with");
                line("# w the corrected rate (rad/s) and w' its time derivative (rad/s^2):");
                line("#   f = f_c - e,   A = [w' x] + [w x]^2   (a point r on the body accelerates by A r)");
                line("#   e_x = tau (w x f_c)_x");
                line("#   e_y = (A r_y)_y + tau (w x f_c)_y     r_y = accel.lever_arm_y_m (y accel from the x one)");
                line("#   e_z = (A r_z)_z + tau (w x f_c)_z     r_z = accel.lever_arm_z_m (z accel from the x one)");
                line("#   tau = accel.time_delay_s: the accelerometers are tau late, f_meas(t) = f(t - tau), and");
                line("#   on a base that does not translate f(t - tau) = f + tau w x f. (For a moving vehicle,");
                line("#   delay the gyro stream by tau instead.) f is then the specific force at the x");
                line("#   accelerometer, the navigation point. For increments: dv = (f_c - e) dt.");
            }
        }
        let on_stage1 = source.run.get("stage1_applied").is_some_and(|v| v.is_object() || v == true);
        if self.accel.is_some() && on_stage1 && source.accel_stage1.is_none() {
            // The station applied a stage-1 record that this result does not carry.
            line("#");
            line("# NOTE: this result was computed on stage-1 corrected accelerometer output");
            line("#   (run.stage1_applied), and it does not carry that record: its accelerometer block");
            line("#   applies to the output of the stage-1 record's own compensation file, not to the");
            line("#   raw output. Load that file's accel block first, then this one.");
        }
        line("# Lines: '#' starts a comment; otherwise 'key value...' separated by blanks.");
        line("# Numbers are decimal floating point (strtod reads them).");
        line("");
        line(&format!("format {}", self.format()));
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
        if let Some(x) = &self.accel_extended {
            let vecs = [
                &x.scale_factor_sigma,
                &x.misalignment_sigma_rad,
                &x.lever_arm_y_m,
                &x.lever_arm_y_sigma_m,
                &x.lever_arm_z_m,
                &x.lever_arm_z_sigma_m,
            ];
            line("");
            line("# information only: 1-sigma of the scale factors (x y z) and misalignments (yx zx zy) in C");
            for (key, v) in EXTENDED_VEC_KEYS.iter().zip(vecs) {
                if *key == "lever_arm_y_m" {
                    line("# the size effect and the delay");
                }
                line(&format!("accel.{key} {}", v3(v)));
            }
            line(&format!("accel.time_delay_s {:e}", x.time_delay_s));
            line(&format!("accel.time_delay_sigma_s {:e}", x.time_delay_sigma_s));
        }
        s
    }
}

/// `station.comp/2`'s three-number accelerometer keys, in
/// [`PartialExtended::vecs`] order.
const EXTENDED_VEC_KEYS: [&str; 6] = [
    "scale_factor_sigma",
    "misalignment_sigma_rad",
    "lever_arm_y_m",
    "lever_arm_y_sigma_m",
    "lever_arm_z_m",
    "lever_arm_z_sigma_m",
];

#[derive(Default)]
struct PartialExtended {
    vecs: [Option<Vector3<f64>>; 6],
    delay: Option<f64>,
    delay_sigma: Option<f64>,
    first_line: Option<usize>,
}

impl PartialExtended {
    fn finish(self) -> Result<AccelExtendedTerms, ExportError> {
        let missing =
            |what: &str| ExportError::Parse { line: 0, reason: format!("{COMP_FORMAT_2}: no accel.{what} line") };
        let v = |k: usize| self.vecs[k].ok_or_else(|| missing(EXTENDED_VEC_KEYS[k]));
        Ok(AccelExtendedTerms {
            scale_factor_sigma: v(0)?,
            misalignment_sigma_rad: v(1)?,
            lever_arm_y_m: v(2)?,
            lever_arm_y_sigma_m: v(3)?,
            lever_arm_z_m: v(4)?,
            lever_arm_z_sigma_m: v(5)?,
            time_delay_s: self.delay.ok_or_else(|| missing("time_delay_s"))?,
            time_delay_sigma_s: self.delay_sigma.ok_or_else(|| missing("time_delay_sigma_s"))?,
        })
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
