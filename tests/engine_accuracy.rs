//! Accuracy of the engine on the simulator with the paper's Table 1 truth.

use station::config::Config;
use station::engine::{calibrate, predict_sigmas};
use station::result::CalibrationResult;
use station::simrun::simulate;

/// (name, estimate, sigma, truth) for the 15 parameters.
fn rows(est: &CalibrationResult, truth: &CalibrationResult) -> Vec<(String, f64, f64, f64)> {
    let (g, a) = (est.gyro.as_ref().unwrap(), est.accel.as_ref().unwrap());
    let (tg, ta) = (truth.gyro.as_ref().unwrap(), truth.accel.as_ref().unwrap());
    let mut v = Vec::new();
    for k in 0..3 {
        v.push((format!("bias_{k}"), g.bias_deg_h[k], g.bias_sigma_deg_h[k], tg.bias_deg_h[k]));
    }
    for k in 0..3 {
        v.push((format!("sf_{k}"), g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k], tg.scale_factor_ppm[k]));
    }
    let (m, ms, tm) =
        (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array(), tg.misalignment_arcsec.to_array());
    for k in 0..6 {
        v.push((format!("mis_{}", station::result::Misalignment::KEYS[k]), m[k], ms[k], tm[k]));
    }
    for k in 0..3 {
        v.push((format!("accel_{k}"), a.bias_m_s2[k], a.bias_sigma_m_s2[k], ta.bias_m_s2[k]));
    }
    v
}

fn run_seed(cfg: &Config) -> (CalibrationResult, CalibrationResult) {
    let mut samples = Vec::new();
    let run = simulate(cfg, &mut |s| samples.push(*s)).unwrap();
    let est = calibrate(cfg, None, 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {}).unwrap();
    (est, run.truth)
}

#[test]
fn one_seed_debug() {
    let mut cfg = Config::default();
    cfg.sim.seed = 1;
    let env = |k: &str| std::env::var(k).is_ok();
    if env("NOABS") {
        cfg.sim.absorber.deflection_arcsec_per_g = 0.0;
        cfg.sim.absorber.vibration_rms_arcsec = 0.0;
    }
    if env("NODITHER") {
        cfg.sim.dither.amplitude_arcsec = [0.0; 3];
    }
    if env("NONOISE") {
        cfg.sim.gyro.arw_deg_rth = 1e-6;
        cfg.sim.accel.vrw_ug_rthz = 0.01;
    }
    if env("NOTABLE") {
        cfg.sim.table.attitude_error_arcsec = 0.0;
    }
    if env("NOTEMP") {
        cfg.sim.temperature.rise_c = 0.0;
    }
    let t0 = std::time::Instant::now();
    let (est, truth) = run_seed(&cfg);
    eprintln!("time {:?}", t0.elapsed());
    let pred = predict_sigmas(&cfg).unwrap();
    let prow = rows(&pred.result, &truth);
    for (r, p) in rows(&est, &truth).iter().zip(prow) {
        eprintln!(
            "{:8} est {:12.5} truth {:12.5} err {:10.5} sigma {:9.5} pred {:9.5} z {:6.2}",
            r.0,
            r.1,
            r.3,
            r.1 - r.3,
            r.2,
            p.2,
            (r.1 - r.3) / r.2
        );
    }
    eprintln!(
        "{}",
        serde_json::to_string(
            &est.run
                .get("steps")
                .unwrap()
                .as_array()
                .unwrap()
                .iter()
                .map(|s| (s["t_start_s"].clone(), s["up_body"].clone()))
                .collect::<Vec<_>>()
        )
        .unwrap()
    );
}
