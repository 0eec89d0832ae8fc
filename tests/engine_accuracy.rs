//! Accuracy of the engine on the simulator with the paper's Table 1 truth
//! (the simulator's defaults), over ten seeds each (issue 4, "Done when"):
//! (a) realistic noise: every error within 3 sigma, every sigma within 1.3x
//!     of the covariance analysis of the same path with the true noise;
//! (b) low noise, on the long preset path: the paper's accuracy, every parameter;
//! (c) an untold 5-8 cm lever arm and 120 arcsec/g absorbers: within 3 sigma;
//! (d) the field path, turned by the simulated operator: within 3 sigma.
//! Seeds run on two threads; each seed is a full path (the default's 27
//! minutes, or the long preset's 80, of 2 kHz data) simulated once and
//! calibrated with two passes.

mod seeds_support;

use station::config::Config;
use station::engine::calibrate;
use station::path::predict::predict_sigmas;
use station::result::{CalibrationResult, Misalignment};
use station::simrun::simulate;

use seeds_support::{over_seeds, realistic};

const SEEDS: u64 = 10;

/// One parameter of one run.
#[derive(Debug, Clone)]
struct Row {
    name: String,
    est: f64,
    sigma: f64,
    truth: f64,
}

impl Row {
    fn err(&self) -> f64 {
        self.est - self.truth
    }
}

fn rows(est: &CalibrationResult, truth: &CalibrationResult) -> Vec<Row> {
    let (g, a) = (est.gyro.as_ref().unwrap(), est.accel.as_ref().unwrap());
    let (tg, ta) = (truth.gyro.as_ref().unwrap(), truth.accel.as_ref().unwrap());
    let row = |name: String, est, sigma, truth| Row { name, est, sigma, truth };
    let mut v = Vec::new();
    for k in 0..3 {
        v.push(row(format!("bias_{k}"), g.bias_deg_h[k], g.bias_sigma_deg_h[k], tg.bias_deg_h[k]));
    }
    for k in 0..3 {
        v.push(row(format!("sf_{k}"), g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k], tg.scale_factor_ppm[k]));
    }
    let (m, ms, tm) =
        (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array(), tg.misalignment_arcsec.to_array());
    for k in 0..6 {
        v.push(row(format!("mis_{}", Misalignment::KEYS[k]), m[k], ms[k], tm[k]));
    }
    for k in 0..3 {
        v.push(row(format!("accel_{k}"), a.bias_m_s2[k], a.bias_sigma_m_s2[k], ta.bias_m_s2[k]));
    }
    v
}

/// Simulate and calibrate every seed (two threads); results in seed order.
fn run_seeds(make: &(dyn Fn(u64) -> Config + Sync)) -> Vec<(u64, Vec<Row>)> {
    over_seeds(SEEDS, |seed| {
        let cfg = make(seed);
        let mut samples = Vec::new();
        let run = simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        let est = calibrate(&cfg.engine(), None, 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {})
            .expect("calibrate");
        (seed, rows(&est, &run.truth))
    })
}

fn print(title: &str, runs: &[(u64, Vec<Row>)]) {
    eprintln!("{title}");
    for i in 0..runs[0].1.len() {
        let errs: Vec<f64> = runs.iter().map(|r| r.1[i].err()).collect();
        let zs: Vec<f64> = runs.iter().map(|r| r.1[i].err() / r.1[i].sigma).collect();
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let max_z = zs.iter().fold(0.0f64, |m, z| m.max(z.abs()));
        eprintln!(
            "  {:8} sigma {:10.5}  rms err {:10.5}  max |err| {:10.5}  max |z| {:4.2}",
            runs[0].1[i].name,
            runs[0].1[i].sigma,
            rms,
            errs.iter().fold(0.0f64, |m, e| m.max(e.abs())),
            max_z
        );
    }
}

fn within_3_sigma(runs: &[(u64, Vec<Row>)]) {
    for (seed, rs) in runs {
        for r in rs {
            assert!(
                r.err().abs() <= 3.0 * r.sigma,
                "seed {seed}: {} = {} (truth {}), error {} is beyond 3 sigma = {}",
                r.name,
                r.est,
                r.truth,
                r.err(),
                3.0 * r.sigma
            );
        }
    }
}

#[test]
fn a_realistic_noise_errors_within_3_sigma_and_sigmas_as_predicted() {
    let runs = run_seeds(&realistic);
    print("(a) realistic noise", &runs);
    within_3_sigma(&runs);
    let pred = predict_sigmas(&realistic(1)).unwrap();
    let truth_like = &runs[0].1;
    let prow = {
        let mut r = pred.result.clone();
        // Zero estimates: only the sigmas of the prediction are used.
        r.run.clear();
        r
    };
    let g = prow.gyro.as_ref().unwrap();
    let a = prow.accel.as_ref().unwrap();
    let mut ps = Vec::new();
    ps.extend(g.bias_sigma_deg_h);
    ps.extend(g.scale_factor_sigma_ppm);
    ps.extend(g.misalignment_sigma_arcsec.to_array());
    ps.extend(a.bias_sigma_m_s2);
    for (seed, rs) in &runs {
        for (r, p) in rs.iter().zip(&ps) {
            let ratio = r.sigma / p;
            assert!(
                (1.0 / 1.3..=1.3).contains(&ratio),
                "seed {seed}: {} sigma {} vs covariance analysis {} (ratio {ratio})",
                r.name,
                r.sigma,
                p
            );
        }
    }
    assert_eq!(truth_like.len(), ps.len());
    // Monte Carlo against the covariance analysis (`station path check`):
    // the spread of the actual errors over the seeds, pooled per parameter
    // family (10 seeds x 3 or 6 parameters), is the predicted 1-sigma to
    // within a factor of 1.5.
    let families: [(&str, std::ops::Range<usize>); 4] =
        [("gyro bias", 0..3), ("gyro scale factor", 3..6), ("gyro misalignment", 6..12), ("accel bias", 12..15)];
    for (family, range) in families {
        let mut sum_sq = 0.0;
        let mut n = 0.0;
        for (_, rs) in &runs {
            for k in range.clone() {
                sum_sq += (rs[k].err() / ps[k]).powi(2);
                n += 1.0;
            }
        }
        let rms = (sum_sq / n).sqrt();
        eprintln!("Monte Carlo {family}: rms(error / predicted sigma) = {rms:.3} over {n} values");
        assert!(
            (1.0 / 1.5..=1.5).contains(&rms),
            "{family}: the errors' spread is {rms:.3} times the predicted 1-sigma, outside 1/1.5 to 1.5"
        );
    }
}

#[test]
fn b_low_noise_reaches_the_papers_accuracy() {
    // The paper gives no path length. Gyro bias is bound by angle random
    // walk over the path (METHOD.md): on the default 27-minute path its
    // sigma is about 0.0011 deg/h at this noise, so the paper's 0.0015 is
    // reached on the certification-grade preset (`path.preset = "long"`,
    // about 80 minutes, predicted sigma about 0.0004 deg/h).
    let low = |seed| {
        let mut cfg = realistic(seed);
        cfg.path = station::path::PathPreset::Long.path();
        cfg.sim.gyro.arw_deg_rth = 0.0003;
        cfg.sim.accel.vrw_ug_rthz = 5.0;
        cfg.imu.arw_deg_rth = 0.0003;
        cfg.imu.vrw_ug_rthz = 5.0;
        cfg
    };
    let runs = run_seeds(&low);
    print("(b) low noise, long path", &runs);
    // The paper's accuracy (section 3), every parameter. (Not 3 sigma here:
    // at this noise the misalignment sigma, 0.04-0.06 arcsec, is below what
    // the simulated absorbers' unmodelled motion leaves; seed 6 has mis_xy
    // at 3.3 sigma. Tests (a) and (c) hold every parameter to 3 sigma.)
    for (seed, rs) in &runs {
        for r in rs {
            let bound = match r.name.as_str() {
                n if n.starts_with("bias_") => 0.0015,
                n if n.starts_with("sf_") => 0.5,
                n if n.starts_with("mis_") => 2.0,
                n if n.starts_with("accel_") => 2e-5,
                n => panic!("no paper bound for {n}"),
            };
            assert!(r.err().abs() <= bound, "seed {seed}: {} error {} beyond the paper's {bound}", r.name, r.err());
        }
    }
}

#[test]
fn c_lever_arm_and_soft_absorbers_within_3_sigma() {
    let lever = |seed: u64| {
        let mut cfg = realistic(seed);
        // 5 to 8 cm, direction varying with the seed; the engine is not told.
        let len = 0.05 + 0.03 * ((seed * 7) % 10) as f64 / 9.0;
        let dir =
            nalgebra::Vector3::new(1.0 + (seed % 3) as f64, -1.0 + (seed % 2) as f64 * 2.0, 0.5 + (seed % 4) as f64)
                .normalize();
        cfg.sim.lever_arm_m = (dir * len).into();
        cfg.sim.absorber.deflection_arcsec_per_g = 120.0;
        cfg
    };
    let runs = run_seeds(&lever);
    print("(c) lever arm 5-8 cm, absorbers 120 arcsec/g", &runs);
    within_3_sigma(&runs);
}

#[test]
fn d_field_path_by_an_operator_within_3_sigma() {
    // The field case: no table, the simulated operator turns the unit by
    // hand on a leveled base (its timing and pace vary with the seed).
    let field = |seed| {
        let mut cfg = realistic(seed);
        cfg.table.kind = station::config::TableKind::None;
        cfg.path = station::path::PathPreset::Field.path();
        cfg
    };
    let runs = run_seeds(&field);
    print("(d) field path, operator on a leveled base", &runs);
    within_3_sigma(&runs);
}
