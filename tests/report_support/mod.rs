//! Shared by the report and export tests: a synthetic calibration result
//! with a convergence history shaped like a real run (sigmas shrinking as
//! the steps excite the states), for tests that do not need the engine.
#![allow(dead_code)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use station::report::ConvergenceRecorder;
use station::result::{AccelResult, CalibrationResult, GyroResult, Misalignment, UnitIdent};

/// The paper's Table 1 truth (METHOD.md).
pub fn paper_truth() -> CalibrationResult {
    let mut r = CalibrationResult::new(UnitIdent { model: "RLG-IMU".into(), serial_number: "SN0001".into() });
    r.gyro = Some(GyroResult {
        bias_deg_h: [0.05; 3],
        bias_sigma_deg_h: [0.0; 3],
        scale_factor_ppm: [100.0, 50.0, 100.0],
        scale_factor_sigma_ppm: [0.0; 3],
        misalignment_arcsec: Misalignment::from_array([-57.58, 112.83, -21.66, 25.26, -13.88, 141.09]),
        misalignment_sigma_arcsec: Misalignment::default(),
    });
    r.accel = Some(AccelResult { bias_m_s2: [1e-4; 3], bias_sigma_m_s2: [0.0; 3], extended: None });
    r
}

/// An "estimate" of `truth` with the given sigmas, each value off the truth
/// by `frac` (0..1) of its sigma with a random sign.
pub fn estimate_of(truth: &CalibrationResult, sig: [f64; 4], frac: f64, rng: &mut ChaCha8Rng) -> CalibrationResult {
    let mut r = truth.clone();
    let mut off = |s: f64| s * frac * if rng.random::<bool>() { 1.0 } else { -1.0 };
    let g = r.gyro.as_mut().unwrap();
    for i in 0..3 {
        g.bias_deg_h[i] += off(sig[0]);
        g.bias_sigma_deg_h[i] = sig[0];
        g.scale_factor_ppm[i] += off(sig[1]);
        g.scale_factor_sigma_ppm[i] = sig[1];
    }
    let mut m = g.misalignment_arcsec.to_array();
    for x in m.iter_mut() {
        *x += off(sig[2]);
    }
    g.misalignment_arcsec = Misalignment::from_array(m);
    g.misalignment_sigma_arcsec = Misalignment::from_array([sig[2]; 6]);
    let a = r.accel.as_mut().unwrap();
    for i in 0..3 {
        a.bias_m_s2[i] += off(sig[3]);
        a.bias_sigma_m_s2[i] = sig[3];
    }
    r
}

/// Final sigmas of the synthetic run: bias deg/h, sf ppm, mis arcsec, accel m/s^2.
pub const FINAL_SIGMAS: [f64; 4] = [0.003, 0.2, 0.2, 1e-5];

/// A 30-minute six-step run: an estimate a second, the steps every 5
/// minutes, zero-velocity residuals at 10 Hz while still.
pub fn synthetic_run(seed: u64) -> CalibrationResult {
    let truth = paper_truth();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rec = ConvergenceRecorder::default();
    let t0 = 1000.0;
    let dur = 1800.0;
    for k in 0..6 {
        rec.observe_step(t0 + 300.0 * k as f64, k);
    }
    let mut last = None;
    for s in 1..=dur as usize {
        let t = t0 + s as f64;
        let shrink = (dur / s as f64).sqrt() * 3.0;
        let sig = FINAL_SIGMAS.map(|x| x * shrink);
        let e = estimate_of(&truth, sig, 0.5 * rng.random::<f64>(), &mut rng);
        rec.observe_estimate(t, &e);
        last = Some(e);
    }
    for i in 0..(dur as usize * 10) {
        let t = t0 + i as f64 * 0.1;
        if (t - t0) % 300.0 > 30.0 {
            let n = |r: &mut ChaCha8Rng| (r.random::<f64>() - 0.5) * 2e-4;
            rec.observe_residual(t, [n(&mut rng), n(&mut rng), n(&mut rng)]);
        }
    }
    let mut r = estimate_of(&truth, FINAL_SIGMAS, 0.5, &mut rng);
    let _ = last;
    r.run.insert("stage".into(), 2.into());
    r.run.insert("config_digest".into(), "0123abcd".into());
    r.run.insert("unobservable".into(), serde_json::json!([]));
    rec.write_into(&mut r);
    r
}
