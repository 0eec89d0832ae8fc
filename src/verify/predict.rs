//! The drift a unit with residual errors of a given size should show: a
//! Monte Carlo of the same alignment and navigator ([`super::nav`]) over
//! ideal static increments at the measured attitude, each run with
//!
//! - a constant residual gyro bias per body axis drawn from N(0, sigma^2)
//!   (the compensation file's `gyro.bias_sigma_rad_s`),
//! - a constant residual accelerometer bias per axis, N(0, sigma^2)
//!   (`accel.bias_sigma_m_s2`),
//! - white rate and specific-force noise at the data sheet's ARW and VRW
//!   (`imu.arw_deg_rth`, `imu.vrw_ug_rthz`), over the alignment and the
//!   navigation alike (so the heading error that noise leaves in the
//!   gyrocompass is in it).
//!
//! Each run's drift and CEP are taken exactly as for the capture; the
//! prediction is their median and central 95 % interval. Residual scale
//! factor and misalignment errors are left out: on a still unit they act as
//! a bias of sigma times Earth rate (0.2 ppm or 0.2 arcsec of 15 deg/h is
//! below 2e-5 deg/h), far under the bias sigma.

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub use super::metrics::quantile;
use super::metrics::{metrics, ErrorPoint, Metrics};
use super::nav::{static_increments, FreeInertial};
use crate::engine::align::CoarseAlign;

/// What the prediction rests on, SI.
#[derive(Debug, Clone)]
pub struct PredictionInput {
    /// The attitude the capture's alignment found (the truth for the runs).
    pub q_bn: UnitQuaternion<f64>,
    pub latitude_rad: f64,
    pub height_m: f64,
    pub gravity_m_s2: Option<f64>,
    pub align_s: f64,
    pub navigate_s: f64,
    pub sample_every_s: f64,
    pub gyro_bias_sigma_rad_s: Vector3<f64>,
    pub accel_bias_sigma_m_s2: Vector3<f64>,
    /// White rate noise density, rad/sqrt(s).
    pub arw_rad_rts: f64,
    /// White specific-force noise density, m/s^2/sqrt(Hz) = m/s/sqrt(s).
    pub vrw_m_s_rts: f64,
    pub runs: u32,
    pub seed: u64,
}

/// Step of the Monte Carlo runs: white noise has the same effect at any
/// step, and the Schuler loop (84 min) is far slower.
const STEP_S: f64 = 0.5;

/// Each run's metrics, in run order.
pub fn monte_carlo(p: &PredictionInput) -> Vec<Metrics> {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let normal3 = |rng: &mut ChaCha8Rng| {
        Vector3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng))
    };
    let (dth_dt, dv_dt) = static_increments(&p.q_bn, p.latitude_rad, p.height_m, p.gravity_m_s2, 1.0);
    let steps = (p.navigate_s / STEP_S).round() as usize;
    let every = ((p.sample_every_s / STEP_S).round() as usize).max(1);
    let mut out = Vec::with_capacity(p.runs as usize);
    for _ in 0..p.runs {
        let bg = normal3(&mut rng).component_mul(&p.gyro_bias_sigma_rad_s);
        let ba = normal3(&mut rng).component_mul(&p.accel_bias_sigma_m_s2);
        // The alignment sees the mean over align_s: the noise's sum over it.
        let mut align = CoarseAlign::default();
        let t = p.align_s;
        let n_th = normal3(&mut rng) * p.arw_rad_rts * t.sqrt();
        let n_dv = normal3(&mut rng) * p.vrw_m_s_rts * t.sqrt();
        align.add(&((dth_dt + bg) * t + n_th), &((dv_dt + ba) * t + n_dv), t);
        let Ok(q0) = align.solve() else { continue };
        let mut nav = FreeInertial::new(q0, p.latitude_rad, p.height_m, p.gravity_m_s2);
        let (s_th, s_dv) = (p.arw_rad_rts * STEP_S.sqrt(), p.vrw_m_s_rts * STEP_S.sqrt());
        let mut series = Vec::with_capacity(steps / every + 1);
        for k in 1..=steps {
            let dth = (dth_dt + bg) * STEP_S + normal3(&mut rng) * s_th;
            let dv = (dv_dt + ba) * STEP_S + normal3(&mut rng) * s_dv;
            nav.update(&dth, &dv, STEP_S);
            if k % every == 0 {
                series.push(ErrorPoint::of(&nav, p.latitude_rad, k as f64 * STEP_S));
            }
        }
        if let Some(m) = metrics(&series) {
            out.push(m);
        }
    }
    out
}
