//! Stage 2 with `filter.model = "extended"` started from a stage-1 record
//! (issue 13): the extended model's accelerometer states start from the
//! record's sigmas (its six misalignments mapped onto the three), and the
//! results are consistent. Ten seeds, the field path (stage 1 on the lab's
//! precise table, stage 2 on a leveled base, where the record's sigmas are
//! of the order of what stage 2 measures itself), the unit
//! (scale factors 100-300 ppm, misalignments 20-60 arcsec, accelerometers
//! 1-2 cm apart, 0.2 ms late), realistic noise, dither and absorbers.
//!
//! The record is the unit's stage-1 truth plus an error drawn from the
//! record's own sigmas (those of a live stage 1, README: 0.55 ppm, 0.75
//! arcsec, 5e-6 m/s^2), so the record is honest by construction and the
//! claim is stage 2's: every parameter within 3 sigma, and the rms of
//! error/sigma per family within 1/1.5 to 1.5. The delay is one value per
//! seed: at ten values the rms of a consistent estimate falls below 1/1.5
//! one time in twenty (sqrt(chi^2_10 / 10)), so its lower bound is the
//! 0.5% quantile, 0.46, instead (`rms_lower_bound`); seven families have
//! 30 or 60 values, where 1/1.5 is about that quantile itself.
//!
//! What stage 2 estimates is relative to the record it was given: the
//! front-end applies `A1 = I + dKa1 + Ma1` (six misalignments), so the
//! unit's accelerometers look like `A1^-1 A_true = I + N`. First order,
//! `N = (I + T)(I + S)`: `T` (diagonal and lower triangle, `T_yx = N_yx +
//! N_xy`, ...) is what the extended states see, and the skew `S` (`S_xy =
//! N_xy`, `S_yx = -N_xy`, ...) turns the compensated triad's frame, in which
//! the gyro misalignment is `M - S` (docs/method.md section 5). The truth
//! below is mapped so; the bias is `A_true^-1 (b - b1)`.

mod seeds_support;

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use station::config::{Config, TableKind};
use station::engine::{calibrate, FilterModel};
use station::result::{AccelStage1Result, CalibrationResult, LowerMisalignment, Misalignment};
use station::simrun::simulate;
use station_drivers::sim::{LowerMisalignmentArcsec, SimAccelConfig};

use seeds_support::{over_seeds, realistic};

const SEEDS: u64 = 10;
const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;
/// The record's sigmas: those of a live stage 1 (README, "Stage 1").
const S1_SF_SIGMA_PPM: f64 = 0.55;
const S1_MIS_SIGMA_ARCSEC: f64 = 0.75;
const S1_BIAS_SIGMA_M_S2: f64 = 5e-6;

/// The unit, different every seed (as tests/accel_extended.rs).
fn accel_unit(seed: u64) -> SimAccelConfig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_acce);
    let mut signed = |lo: f64, hi: f64| {
        let v = rng.random_range(lo..hi);
        if rng.random_bool(0.5) {
            v
        } else {
            -v
        }
    };
    let sf = [signed(100.0, 300.0), signed(100.0, 300.0), signed(100.0, 300.0)];
    let mis = LowerMisalignmentArcsec { yx: signed(20.0, 60.0), zx: signed(20.0, 60.0), zy: signed(20.0, 60.0) };
    let mut arm = || {
        let v =
            Vector3::new(signed(0.2, 1.0), signed(0.2, 1.0), signed(0.2, 1.0)).normalize() * signed(0.01, 0.02).abs();
        [v[0], v[1], v[2]]
    };
    let (lever_arm_y_m, lever_arm_z_m) = (arm(), arm());
    SimAccelConfig {
        bias_m_s2: [4.9e-4, -3.4e-4, 5.9e-4],
        scale_factor_ppm: sf,
        misalignment_arcsec: mis,
        lever_arm_y_m,
        lever_arm_z_m,
        time_delay_s: 2.0e-4,
        ..SimAccelConfig::default()
    }
}

/// The stage-1 truth plus an error drawn from the record's sigmas.
fn record(truth: &AccelStage1Result, seed: u64) -> AccelStage1Result {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0057_a9e1);
    let mut n = |s: f64| s * rng.sample::<f64, _>(StandardNormal);
    let mut m = truth.misalignment_arcsec.to_array();
    for x in m.iter_mut() {
        *x += n(S1_MIS_SIGMA_ARCSEC);
    }
    AccelStage1Result {
        bias_m_s2: truth.bias_m_s2.map(|b| b + n(S1_BIAS_SIGMA_M_S2)),
        bias_sigma_m_s2: [S1_BIAS_SIGMA_M_S2; 3],
        scale_factor_ppm: truth.scale_factor_ppm.map(|s| s + n(S1_SF_SIGMA_PPM)),
        scale_factor_sigma_ppm: [S1_SF_SIGMA_PPM; 3],
        misalignment_arcsec: Misalignment::from_array(m),
        misalignment_sigma_arcsec: Misalignment::from_array([S1_MIS_SIGMA_ARCSEC; 6]),
    }
}

/// The lower bound of rms(error/sigma) over `n` values: 1/1.5, or the 0.5%
/// quantile of sqrt(chi^2_n / n) where that is lower (Wilson-Hilferty).
fn rms_lower_bound(n: usize) -> f64 {
    let k = n as f64;
    let h = 2.0 / (9.0 * k);
    let chi2 = k * (1.0 - h - 2.5758 * h.sqrt()).powi(3);
    (chi2 / k).sqrt().min(1.0 / 1.5)
}

/// (family, name, estimate, sigma, truth) of every parameter.
type Row = (&'static str, String, f64, f64, f64);

/// Stage 2's truth relative to the applied record (module notes).
fn rows(est: &CalibrationResult, truth: &CalibrationResult, cfg: &Config, rec: &AccelStage1Result) -> Vec<Row> {
    let (g, a) = (est.gyro.as_ref().unwrap(), est.accel.as_ref().unwrap());
    let x = a.extended.as_ref().expect("the extended keys");
    let (tg, tx) = (truth.gyro.as_ref().unwrap(), truth.accel.as_ref().unwrap().extended.as_ref().unwrap());
    let sa = &cfg.sim.accel;
    let a_true = Matrix3::identity()
        + Matrix3::from_diagonal(&Vector3::from(sa.scale_factor_ppm)) * 1e-6
        + sa.misalignment_arcsec.to_matrix() * ARCSEC;
    let a1 = Matrix3::identity()
        + Matrix3::from_diagonal(&Vector3::from(rec.scale_factor_ppm)) * 1e-6
        + rec.misalignment_arcsec.to_matrix() * ARCSEC;
    let n = a1.try_inverse().unwrap() * a_true - Matrix3::identity();
    let b_total = Vector3::from(sa.bias_m_s2) + Vector3::from(sa.turn_on_bias_m_s2);
    let nabla = a_true.try_inverse().unwrap() * (b_total - Vector3::from(rec.bias_m_s2));
    // Gyro misalignment in the compensated triad's frame: M - S.
    let tm = tg.misalignment_arcsec.to_array();
    let (nxy, nxz, nyz) = (n[(0, 1)] / ARCSEC, n[(0, 2)] / ARCSEC, n[(1, 2)] / ARCSEC);
    // Misalignment order: xy xz yx yz zx zy.
    let gyro_mis = [tm[0] - nxy, tm[1] - nxz, tm[2] + nxy, tm[3] - nyz, tm[4] + nxz, tm[5] + nyz];
    let accel_mis =
        [(n[(1, 0)] + n[(0, 1)]) / ARCSEC, (n[(2, 0)] + n[(0, 2)]) / ARCSEC, (n[(2, 1)] + n[(1, 2)]) / ARCSEC];
    let mut v: Vec<Row> = Vec::new();
    let mut push = |family, name: String, est: f64, sigma: f64, truth: f64| v.push((family, name, est, sigma, truth));
    let (m, ms) = (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array());
    let (am, ams) = (x.misalignment_arcsec.to_array(), x.misalignment_sigma_arcsec.to_array());
    for k in 0..3 {
        push("gyro bias", format!("eps_{k}"), g.bias_deg_h[k], g.bias_sigma_deg_h[k], tg.bias_deg_h[k]);
        push("gyro sf", format!("dk_{k}"), g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k], tg.scale_factor_ppm[k]);
        push("accel bias", format!("nabla_{k}"), a.bias_m_s2[k], a.bias_sigma_m_s2[k], nabla[k]);
        push("accel sf", format!("dka_{k}"), x.scale_factor_ppm[k], x.scale_factor_sigma_ppm[k], n[(k, k)] / 1e-6);
        push("accel mis", format!("Ma_{}", LowerMisalignment::KEYS[k]), am[k], ams[k], accel_mis[k]);
    }
    for k in 0..6 {
        push("gyro mis", format!("M_{}", Misalignment::KEYS[k]), m[k], ms[k], gyro_mis[k]);
    }
    for (axis, e, s, t) in [
        ("y", x.lever_arms_m.y, x.lever_arms_sigma_m.y, tx.lever_arms_m.y),
        ("z", x.lever_arms_m.z, x.lever_arms_sigma_m.z, tx.lever_arms_m.z),
    ] {
        for k in 0..3 {
            // Every component is observable on the field path (a null here fails).
            push("size effect", format!("r{axis}_{}", ["x", "y", "z"][k]), e[k], s[k], t[k]);
        }
    }
    push("delay", "tau".into(), x.time_delay_s, x.time_delay_sigma_s, tx.time_delay_s);
    v
}

#[test]
fn extended_from_a_stage1_record_is_consistent_over_seeds() {
    let runs = over_seeds(SEEDS, |seed| {
        let mut cfg = realistic(seed);
        cfg.table.kind = TableKind::None;
        cfg.path = station::path::PathPreset::Field.path();
        cfg.sim.accel = accel_unit(seed);
        cfg.filter.model = FilterModel::Extended;
        let mut samples = Vec::new();
        let run = simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        let rec = record(run.truth.accel_stage1.as_ref().unwrap(), seed);
        let est = calibrate(&cfg.engine(), Some(&rec), 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {})
            .expect("calibrate");
        assert_eq!(est.run["stage1_applied"], true, "seed {seed}");
        assert_eq!(est.run["filter_model"], "extended", "seed {seed}");
        (seed, rows(&est, &run.truth, &cfg, &rec))
    });
    let mut families: Vec<&'static str> = Vec::new();
    for r in &runs[0].1 {
        if !families.contains(&r.0) {
            families.push(r.0);
        }
    }
    for (name, _, sigma, _) in runs[0].1.iter().map(|r| (&r.1, r.2, r.3, r.4)) {
        let worst = runs
            .iter()
            .filter_map(|(_, rows)| rows.iter().find(|r| &r.1 == name))
            .map(|r| ((r.2 - r.4) / r.3).abs())
            .fold(0.0f64, f64::max);
        eprintln!("  {name:10} sigma (seed 1) {sigma:12.6e}  worst |error/sigma| {worst:.2}");
    }
    assert!((rms_lower_bound(10) - 0.46).abs() < 0.01 && rms_lower_bound(30) == 1.0 / 1.5);
    let mut failures = Vec::new();
    for f in &families {
        let zs: Vec<f64> =
            runs.iter().flat_map(|(_, rows)| rows.iter().filter(|r| r.0 == *f).map(|r| (r.2 - r.4) / r.3)).collect();
        let rms = (zs.iter().map(|z| z * z).sum::<f64>() / zs.len() as f64).sqrt();
        let worst = zs.iter().fold(0.0f64, |m, z| m.max(z.abs()));
        let low = rms_lower_bound(zs.len());
        eprintln!("  family {f:12}: rms(error/sigma) {rms:.3}, worst {worst:.2}, {} values", zs.len());
        if !(low..=1.5).contains(&rms) {
            failures.push(format!("{f}: rms(error/sigma) {rms:.3} outside {low:.3} to 1.5"));
        }
    }
    for (seed, rows) in &runs {
        for (_, name, est, sigma, truth) in rows {
            let z = (est - truth) / sigma;
            if !(*sigma > 0.0 && z.abs() <= 3.0) {
                failures.push(format!("seed {seed}: {name} = {est} (truth {truth}), {z:.2} sigma"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
