//! The simulator's gyro and accelerometer truth agree with each other: a
//! plain strapdown navigator (written here, not the engine's) integrating
//! the counts of an error-free, noise-free unit over the whole default path
//! (re-mounts, multi-revolution turns) stays at zero velocity and on the true
//! attitude. A sign or frame slip anywhere in the truth would tilt the
//! solution and gravity would show it within seconds.
#![allow(clippy::field_reassign_with_default)]

use nalgebra::{Matrix3, Vector3};
use station::config::Config;
use station::simrun::{imu_nominal, lay_out, site, PathMotion};
use station_drivers::sim::world::{exp_so3, log_so3, ARCSEC_RAD, EARTH_RATE_RAD_S};
use station_drivers::sim::{MisalignmentArcsec, Motion, SimImu};

fn quiet(cfg: &mut Config) {
    let s = &mut cfg.sim;
    s.rigid_mount = true;
    s.gyro.bias_deg_h = [0.0; 3];
    s.gyro.scale_factor_ppm = [0.0; 3];
    s.gyro.misalignment_arcsec = MisalignmentArcsec::default();
    s.gyro.arw_deg_rth = 0.0;
    s.accel.turn_on_bias_m_s2 = [0.0; 3];
    s.accel.vrw_ug_rthz = 0.0;
    s.dither.amplitude_arcsec = [0.0; 3];
    s.table.attitude_error_arcsec = 0.0;
    // Sub-quantum weights: the counts carry the truth to 1e-6 arcsec.
    cfg.imu.gyro_pulse_arcsec = [1e-3; 3];
    cfg.imu.accel_pulse_m_s = [1e-8; 3];
}

fn navigate<M: Motion>(cfg: &Config, motion: &M, duration_s: f64) -> (f64, f64, f64) {
    let nom = imu_nominal(&cfg.imu);
    let site = site(&cfg.site);
    let mut imu = SimImu::new(&cfg.sim, site, nom);
    let dt = imu.sample_interval_s();
    let l = cfg.site.latitude_deg.to_radians();
    let w_ie = Vector3::new(0.0, EARTH_RATE_RAD_S * l.cos(), EARTH_RATE_RAD_S * l.sin());
    let g_n = Vector3::new(0.0, 0.0, -site.gravity_m_s2);
    let earth = exp_so3(&(-w_ie * dt));
    let mut c: Matrix3<f64> = motion.pose(0.0).c_m_n;
    let mut v = Vector3::zeros();
    let (mut max_v, mut max_att) = (0.0f64, 0.0f64);
    let n = (duration_s / dt).ceil() as u64;
    for k in 0..n {
        let s = imu.step(motion);
        let dth = Vector3::from_fn(|i, _| f64::from(s.gyro_counts[i]) * nom.gyro_pulse_arcsec[i] * ARCSEC_RAD);
        let dv = Vector3::from_fn(|i, _| f64::from(s.accel_counts[i]) * nom.accel_pulse_m_s[i]);
        // Rotation and sculling-corrected velocity increment in the middle of the sample.
        let dv_b = dv + 0.5 * dth.cross(&dv);
        let c_mid = exp_so3(&(-w_ie * (0.5 * dt))) * c;
        v += c_mid * dv_b + (g_n - 2.0 * w_ie.cross(&v)) * dt;
        c = earth * c * exp_so3(&dth);
        if k % 1000 == 0 {
            max_v = max_v.max(v.norm());
            let err = log_so3(&(c.transpose() * imu.last_truth().c_b_n)).norm() / ARCSEC_RAD;
            max_att = max_att.max(err);
        }
    }
    let end_att = log_so3(&(c.transpose() * imu.last_truth().c_b_n)).norm() / ARCSEC_RAD;
    (max_v, max_att, end_att)
}

#[test]
fn strapdown_of_the_counts_stays_still_over_the_default_path() {
    let mut cfg = Config::default();
    quiet(&mut cfg);
    let (motion, _, _, duration) = lay_out(&cfg).unwrap();
    let PathMotion::Table(tl) = motion else { panic!("the default path is a table path") };
    let (max_v, max_att, end_att) = navigate(&cfg, tl.as_ref(), duration);
    eprintln!("max |v| {max_v:.3e} m/s, max attitude error {max_att:.4} arcsec, at the end {end_att:.4}");
    // 0.01 arcsec of tilt for 100 s would already give 5e-5 m/s.
    assert!(max_att < 0.01, "attitude drifted {max_att} arcsec");
    assert!(max_v < 1e-4, "velocity {max_v} m/s");
}
