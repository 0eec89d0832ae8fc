//! The verifier: a static capture aligned and navigated free-inertially with
//! the compensation applied, its error series and its verdict.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::align::StillAlign;
use super::config::MIN_NAVIGATE_S;
use super::metrics::{metrics, ErrorPoint, Metrics};
use super::nav::FreeInertial;
use super::predict;
use crate::config::Config;
use crate::engine::frontend::{FrontEnd, FrontEndError, NavIncrement};
use crate::engine::units::{DEG, DEG_H, UG_M_S2};
use crate::export::Compensation;

pub const VERIFY_SCHEMA: &str = "station.verify/1";
/// Spacing of the error series, s.
pub const SAMPLE_EVERY_S: f64 = 10.0;
/// Seed of the prediction's Monte Carlo: the same capture gives the same numbers.
const PREDICTION_SEED: u64 = 0x5645_5249_4659;

#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    #[error(transparent)]
    FrontEnd(#[from] FrontEndError),
    #[error("the capture never holds still for the {need_s:.0} s of alignment (verify.align_s; its longest still stretch is {longest_s:.0} s): record the unit still on its mount from the start, or lower verify.align_s")]
    NoAlignment { need_s: f64, longest_s: f64 },
    #[error("alignment: {0}")]
    Align(#[from] crate::engine::align::AlignError),
    #[error("only {navigated_s:.0} s of navigation after the alignment (at least {MIN_NAVIGATE_S:.0} s needed for a drift rate): record a longer static capture")]
    TooShort { navigated_s: f64 },
}

/// What the residual errors predict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub rule: String,
    pub runs: u32,
    pub drift_nmi_h_median: f64,
    /// Central 95 % of the runs.
    pub drift_nmi_h_interval: [f64; 2],
    pub cep_m_median: f64,
    pub cep_m_interval: [f64; 2],
    pub gyro_bias_sigma_deg_h: [f64; 3],
    pub accel_bias_sigma_ug: [f64; 3],
    pub arw_deg_rth: f64,
    pub vrw_ug_rthz: f64,
}

/// The verification of one static capture (`station.verify/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    pub schema: String,
    pub compensated: bool,
    /// The compensation file's unit, when one was applied.
    pub comp_serial_number: Option<String>,
    pub align_s: f64,
    /// When the alignment ended, capture time, s.
    pub align_end_t_s: f64,
    /// The aligned attitude: heading of body x (deg from north towards
    /// east) and the elevation of body x and y above level (deg).
    pub heading_deg: f64,
    pub x_elevation_deg: f64,
    pub y_elevation_deg: f64,
    pub latitude_deg: f64,
    #[serde(flatten)]
    pub metrics: Metrics,
    pub predicted_drift_nmi_h: Option<f64>,
    /// Whether the measured drift lies in the prediction's 95 % interval.
    pub within_prediction: Option<bool>,
    pub prediction: Option<Prediction>,
    /// Seconds of the navigation the front-end did not call still (a static capture has none).
    pub moving_s: f64,
    pub notes: Vec<String>,
    pub series: Vec<ErrorPoint>,
}

enum Phase {
    Aligning { align: StillAlign, t_start_s: f64 },
    Navigating { nav: Box<FreeInertial>, t0_s: f64, next_sample_s: f64, end_t_s: f64 },
    Ended,
}

/// Feeds a capture's samples through the front-end, the alignment and the navigation.
pub struct Verifier {
    cfg: Config,
    comp: Option<Compensation>,
    front_end: FrontEnd,
    out: Vec<NavIncrement>,
    phase: Phase,
    longest_still_s: f64,
    q_aligned: Option<UnitQuaternion<f64>>,
    align_end_t_s: f64,
    series: Vec<ErrorPoint>,
    moving_s: f64,
    notes: Vec<String>,
}

impl Verifier {
    /// `comp`: the compensation applied to every increment (`None`: `--no-comp`).
    pub fn new(cfg: &Config, comp: Option<Compensation>) -> Result<Self, VerifyError> {
        // No stage-1 in the front-end: the file's accelerometer triad carries it.
        Ok(Self {
            cfg: cfg.clone(),
            comp,
            front_end: FrontEnd::new(&cfg.engine(), None)?,
            out: Vec::new(),
            phase: Phase::Aligning { align: Self::new_align(cfg), t_start_s: f64::NAN },
            longest_still_s: 0.0,
            q_aligned: None,
            align_end_t_s: f64::NAN,
            series: Vec::new(),
            moving_s: 0.0,
            notes: Vec::new(),
        })
    }

    fn new_align(cfg: &Config) -> StillAlign {
        StillAlign::new(cfg.verify.align_s, cfg.noise.angle_average_s)
    }

    pub fn push(&mut self, s: &station_drivers::imu::Sample) {
        self.front_end.push(s, &mut self.out);
        let incs = std::mem::take(&mut self.out);
        for inc in &incs {
            self.increment(inc);
        }
        self.out = incs;
        self.out.clear();
    }

    fn compensated(&self, inc: &NavIncrement) -> (Vector3<f64>, Vector3<f64>) {
        match &self.comp {
            None => (inc.dtheta_rad, inc.dv_m_s),
            Some(c) => (
                c.gyro.as_ref().map_or(inc.dtheta_rad, |g| g.apply_increment(&inc.dtheta_rad, inc.dt_s)),
                c.accel.as_ref().map_or(inc.dv_m_s, |a| a.apply_increment(&inc.dv_m_s, inc.dt_s)),
            ),
        }
    }

    fn increment(&mut self, inc: &NavIncrement) {
        let (dth, dv) = self.compensated(inc);
        let lat = self.cfg.site.latitude_deg * DEG;
        match &mut self.phase {
            Phase::Aligning { align, t_start_s } => {
                if inc.gap || !inc.still || !inc.gyro_valid {
                    // Only unbroken stillness aligns: start again.
                    *align = Self::new_align(&self.cfg);
                    *t_start_s = f64::NAN;
                    return;
                }
                if t_start_s.is_nan() {
                    *t_start_s = inc.t_s - inc.dt_s;
                }
                align.add(&dth, &dv, inc.dt_s);
                self.longest_still_s = self.longest_still_s.max(align.duration_s);
                if align.done() {
                    let q = match align.solve() {
                        Ok((q, _rate)) => q,
                        Err(e) => {
                            self.notes.push(format!("alignment at {:.0} s failed: {e}", inc.t_s));
                            *align = Self::new_align(&self.cfg);
                            return;
                        }
                    };
                    self.q_aligned = Some(q);
                    self.align_end_t_s = inc.t_s;
                    let nav = FreeInertial::new(q, lat, self.cfg.site.height_m, self.cfg.site.gravity_m_s2);
                    self.phase = Phase::Navigating {
                        nav: Box::new(nav),
                        t0_s: inc.t_s,
                        next_sample_s: SAMPLE_EVERY_S,
                        end_t_s: inc.t_s,
                    };
                }
            }
            Phase::Navigating { nav, t0_s, next_sample_s, end_t_s } => {
                if inc.gap {
                    // The navigation cannot cross what the front-end could not bridge.
                    self.notes.push(format!(
                        "a gap too long to bridge at capture time {:.1} s ended the navigation there",
                        inc.t_s
                    ));
                    self.phase = Phase::Ended;
                    return;
                }
                if !inc.still {
                    self.moving_s += inc.dt_s;
                }
                nav.update(&dth, &dv, inc.dt_s);
                *end_t_s = inc.t_s;
                let t = inc.t_s - *t0_s;
                if t + 1e-9 >= *next_sample_s {
                    self.series.push(ErrorPoint::of(nav, lat, t));
                    *next_sample_s += SAMPLE_EVERY_S;
                }
            }
            Phase::Ended => {}
        }
    }

    /// The verification, with the prediction when a compensation was applied.
    pub fn finish(mut self) -> Result<Verification, VerifyError> {
        let mut out = std::mem::take(&mut self.out);
        self.front_end.flush(&mut out);
        for inc in &out {
            self.increment(inc);
        }
        let lat = self.cfg.site.latitude_deg * DEG;
        if let Phase::Navigating { nav, t0_s, end_t_s, .. } = &self.phase {
            // The last point at the very end, so the duration is the whole navigation.
            let t = end_t_s - t0_s;
            if self.series.last().is_none_or(|p| p.t_s < t - 1e-9) {
                self.series.push(ErrorPoint::of(nav, lat, t));
            }
        }
        let Some(q) = self.q_aligned else {
            return Err(VerifyError::NoAlignment { need_s: self.cfg.verify.align_s, longest_s: self.longest_still_s });
        };
        let m = metrics(&self.series).unwrap_or(Metrics {
            duration_s: 0.0,
            drift_nmi_h: f64::NAN,
            cep_m: f64::NAN,
            final_radial_error_m: f64::NAN,
            max_radial_error_m: f64::NAN,
            velocity_error_rms_m_s: f64::NAN,
            velocity_error_max_m_s: f64::NAN,
        });
        if m.duration_s < MIN_NAVIGATE_S {
            return Err(VerifyError::TooShort { navigated_s: m.duration_s });
        }
        if self.moving_s >= 1.0 {
            self.notes.push(format!(
                "the front-end saw {:.0} s of motion during the navigation: the unit was not static, so the position error is not the navigation error alone",
                self.moving_s
            ));
        }
        let prediction = self.comp.as_ref().map(|c| self.predict(c, q, m.duration_s));
        let (heading, x_elev, y_elev) = attitude_deg(&q);
        let within = prediction
            .as_ref()
            .map(|p| m.drift_nmi_h >= p.drift_nmi_h_interval[0] && m.drift_nmi_h <= p.drift_nmi_h_interval[1]);
        Ok(Verification {
            schema: VERIFY_SCHEMA.into(),
            compensated: self.comp.is_some(),
            comp_serial_number: self.comp.as_ref().map(|c| c.serial_number.clone()),
            align_s: self.cfg.verify.align_s,
            align_end_t_s: self.align_end_t_s,
            heading_deg: heading,
            x_elevation_deg: x_elev,
            y_elevation_deg: y_elev,
            latitude_deg: self.cfg.site.latitude_deg,
            metrics: m,
            predicted_drift_nmi_h: prediction.as_ref().map(|p| p.drift_nmi_h_median),
            within_prediction: within,
            prediction,
            moving_s: self.moving_s,
            notes: self.notes,
            series: self.series,
        })
    }

    fn predict(&self, comp: &Compensation, q: UnitQuaternion<f64>, navigate_s: f64) -> Prediction {
        let gyro_sigma = comp.gyro.as_ref().map_or(Vector3::zeros(), |g| g.bias_sigma);
        let accel_sigma = comp.accel.as_ref().map_or(Vector3::zeros(), |a| a.bias_sigma);
        let imu = &self.cfg.imu;
        let input = predict::PredictionInput {
            q_bn: q,
            latitude_rad: self.cfg.site.latitude_deg * DEG,
            height_m: self.cfg.site.height_m,
            gravity_m_s2: self.cfg.site.gravity_m_s2,
            align_s: self.cfg.verify.align_s,
            navigate_s,
            sample_every_s: SAMPLE_EVERY_S,
            gyro_bias_sigma_rad_s: gyro_sigma,
            accel_bias_sigma_m_s2: accel_sigma,
            arw_rad_rts: imu.arw_deg_rth * DEG / 60.0,
            vrw_m_s_rts: imu.vrw_ug_rthz * UG_M_S2,
            runs: self.cfg.verify.prediction_runs,
            seed: PREDICTION_SEED,
        };
        let runs = predict::monte_carlo(&input);
        let drift: Vec<f64> = runs.iter().map(|m| m.drift_nmi_h).collect();
        let cep: Vec<f64> = runs.iter().map(|m| m.cep_m).collect();
        let q = predict::quantile;
        Prediction {
            rule: "Monte Carlo of this alignment and navigator on ideal static data at the aligned attitude: \
                   constant residual biases drawn from the compensation file's bias sigmas, white noise at \
                   imu.arw_deg_rth and imu.vrw_ug_rthz; median and central 95 % of the runs' drift"
                .into(),
            runs: runs.len() as u32,
            drift_nmi_h_median: q(&drift, 0.5),
            drift_nmi_h_interval: [q(&drift, 0.025), q(&drift, 0.975)],
            cep_m_median: q(&cep, 0.5),
            cep_m_interval: [q(&cep, 0.025), q(&cep, 0.975)],
            gyro_bias_sigma_deg_h: (gyro_sigma / DEG_H).into(),
            accel_bias_sigma_ug: (accel_sigma / UG_M_S2).into(),
            arw_deg_rth: imu.arw_deg_rth,
            vrw_ug_rthz: imu.vrw_ug_rthz,
        }
    }
}

/// Of `C_b^n` (ENU), deg: the heading of body x (from north towards east)
/// and the elevations of body x and body y above level.
pub fn attitude_deg(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let c = q.to_rotation_matrix();
    let x = c * Vector3::x();
    let y = c * Vector3::y();
    let heading = x[0].atan2(x[1]).to_degrees().rem_euclid(360.0);
    let elevation = |v: Vector3<f64>| v[2].clamp(-1.0, 1.0).asin().to_degrees();
    (heading, elevation(x), elevation(y))
}

/// [`Verifier`] over a whole sequence of samples.
pub fn verify_samples(
    cfg: &Config,
    comp: Option<Compensation>,
    samples: impl IntoIterator<Item = station_drivers::imu::Sample>,
) -> Result<Verification, VerifyError> {
    let mut v = Verifier::new(cfg, comp)?;
    for s in samples {
        v.push(&s);
    }
    v.finish()
}
