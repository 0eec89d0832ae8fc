//! Stage 1 then stage 2 on one simulated unit whose accelerometers have
//! their stage-1 errors (bias, scale factor, misalignment), over seeds 1-4:
//! stage 1's stored parameters, applied in stage 2, keep the engine's
//! accuracy bounds (every error within 3 sigma, tests/engine_accuracy.rs),
//! the sigma including the stage-1 record's own uncertainty (the consider
//! analysis, `engine::filter::kalman::Consider`); without them the stage-2
//! accelerometer bias is off by the stage-1 bias.
//!
//! Without the consider part (the filter's `P` alone) seed 3 fails: gyro
//! mis_zx z = -4.96 on the default path (on the earlier path: seed 2 mis_zx
//! z = 3.03); with it the worst is z = 2.73 (seed 1 gyro bias z, whose sigma
//! stage 1 hardly touches). The
//! simulator knows the record's true error `c`; the sensitivity `S` the
//! result reports accounts for the leak: `error + S c` is within 3 of the
//! filter's own sigma.

mod seeds_support;

use serde_json::Value;
use station::cli::stage1 as cli;
use station::config::Config;
use station::engine::calibrate;
use station::result::{AccelStage1Result, CalibrationResult, Misalignment};
use station::simrun::simulate;
use station::stage1::store;

use seeds_support::over_seeds;

const SEEDS: u64 = 4;
const CONSIDER: [&str; 9] = ["dka_x", "dka_y", "dka_z", "Ma_xy", "Ma_xz", "Ma_yx", "Ma_yz", "Ma_zx", "Ma_zy"];

/// The record's true error `c = truth - record` (ppm, arcsec) and its
/// sigma, in the order of [`CONSIDER`].
fn record_error(truth: &AccelStage1Result, rec: &AccelStage1Result) -> ([f64; 9], [f64; 9]) {
    let (tm, rm, rs) = (
        truth.misalignment_arcsec.to_array(),
        rec.misalignment_arcsec.to_array(),
        rec.misalignment_sigma_arcsec.to_array(),
    );
    let (mut c, mut sd) = ([0.0; 9], [0.0; 9]);
    for k in 0..3 {
        c[k] = truth.scale_factor_ppm[k] - rec.scale_factor_ppm[k];
        sd[k] = rec.scale_factor_sigma_ppm[k];
    }
    for k in 0..6 {
        c[3 + k] = tm[k] - rm[k];
        sd[3 + k] = rs[k];
    }
    (c, sd)
}

/// (name, estimate, sigma, truth) of the 15 stage-2 parameters.
fn rows(est: &CalibrationResult, truth: &CalibrationResult) -> Vec<(String, f64, f64, f64)> {
    let (g, a) = (est.gyro.as_ref().unwrap(), est.accel.as_ref().unwrap());
    let (tg, ta) = (truth.gyro.as_ref().unwrap(), truth.accel.as_ref().unwrap());
    let mut v = Vec::new();
    for k in 0..3 {
        v.push((format!("bias_{k}"), g.bias_deg_h[k], g.bias_sigma_deg_h[k], tg.bias_deg_h[k]));
        v.push((format!("sf_{k}"), g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k], tg.scale_factor_ppm[k]));
        v.push((format!("accel_{k}"), a.bias_m_s2[k], a.bias_sigma_m_s2[k], ta.bias_m_s2[k]));
    }
    let (m, ms, tm) =
        (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array(), tg.misalignment_arcsec.to_array());
    for k in 0..6 {
        v.push((format!("mis_{}", Misalignment::KEYS[k]), m[k], ms[k], tm[k]));
    }
    v
}

/// The sigmas of one part (`filter` or `stage1`) of `run.stage1_consider`,
/// in the order of [`rows`].
fn part(r: &CalibrationResult, which: &str) -> Vec<f64> {
    let p = &r.run["stage1_consider"][which];
    let f = |v: &Value| v.as_f64().unwrap();
    let (g, a) = (&p["gyro"], &p["accel"]);
    let mut v = Vec::new();
    for k in 0..3 {
        v.push(f(&g["bias_sigma_deg_h"][k]));
        v.push(f(&g["scale_factor_sigma_ppm"][k]));
        v.push(f(&a["bias_sigma_m_s2"][k]));
    }
    for key in Misalignment::KEYS {
        v.push(f(&g["misalignment_sigma_arcsec"][key]));
    }
    v
}

/// The estimates of [`rows`] alone.
fn estimates(r: &CalibrationResult) -> Vec<f64> {
    rows(r, r).iter().map(|r| r.1).collect()
}

/// `run.stage1_consider.sensitivity` (how far an estimate moves per unit of
/// the applied record), in the order of [`rows`], for one consider
/// parameter (result units per ppm or arcsec).
fn sensitivity(r: &CalibrationResult, consider: &str) -> Vec<f64> {
    let s = &r.run["stage1_consider"]["sensitivity"];
    let state = |n: &str| s[n][consider].as_f64().unwrap();
    let mut v = Vec::new();
    for k in 0..3 {
        let ax = ["x", "y", "z"][k];
        v.push(state(&format!("eps_{ax}")));
        v.push(state(&format!("dk_{ax}")));
        v.push(state(&format!("nabla_{ax}")));
    }
    for key in Misalignment::KEYS {
        v.push(state(&format!("M_{key}")));
    }
    v
}

struct SeedRun {
    seed: u64,
    truth: CalibrationResult,
    with: CalibrationResult,
    without: CalibrationResult,
    /// Seed 1 only: the record with zero sigmas, with its Ma_zx and dka_y
    /// moved by `SHIFT_*` (same samples), and `with` again.
    extra: Option<(CalibrationResult, CalibrationResult, CalibrationResult)>,
    record: AccelStage1Result,
}

const SHIFT_MIS_ARCSEC: f64 = 3.0;
const SHIFT_SF_PPM: f64 = 3.0;

fn run_seed(seed: u64) -> SeedRun {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.sim.seed = seed;
    cfg.sim.accel = station_drivers::sim::SimAccelConfig::stage1_example();
    cfg.store.database = tmp.path().join("runs.db");
    cfg.store.results_dir = tmp.path().join("results");
    cfg.capture.dir = tmp.path().join("captures");
    // The engine is told the true noise (as in tests/engine_accuracy.rs).
    cfg.imu.arw_deg_rth = cfg.sim.gyro.arw_deg_rth;
    cfg.imu.vrw_ug_rthz = cfg.sim.accel.vrw_ug_rthz;
    // Stage 1 runs live on the simulated table: faster than the default 50x.
    cfg.sim.speedup = 200.0;

    // Stage 1 on the simulated table, stored for the unit.
    let run = cli::run_accel(&cfg, "SN0001", true).expect("stage 1");
    let rec = store::newest(&cfg.store.results_dir, "SN0001").unwrap().expect("stored");
    assert_eq!(rec.id, run.record.id);
    assert!(rec.consider_sigmas().iter().all(|s| *s > 0.0), "{:?}", rec.consider_sigmas());

    // Stage 2 on the same unit: its stage-1 errors are present.
    let s2 = cfg.clone();
    let mut samples = Vec::new();
    let sim = simulate(&s2, &mut |s| samples.push(*s)).unwrap();
    let cal = |s1: Option<&AccelStage1Result>| {
        calibrate(&s2.engine(), s1, 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {}).unwrap()
    };
    let with = cal(Some(rec.params()));
    let without = cal(None);
    let extra = (seed == 1).then(|| {
        let mut zero = rec.params().clone();
        zero.scale_factor_sigma_ppm = [0.0; 3];
        zero.misalignment_sigma_arcsec = Misalignment::from_array([0.0; 6]);
        let mut shifted = rec.params().clone();
        shifted.misalignment_arcsec.zx += SHIFT_MIS_ARCSEC;
        shifted.scale_factor_ppm[1] += SHIFT_SF_PPM;
        (cal(Some(&zero)), cal(Some(&shifted)), cal(Some(rec.params())))
    });
    SeedRun { seed, truth: sim.truth, with, without, extra, record: rec.params().clone() }
}

#[test]
fn stage2_with_stored_stage1_compensation_holds_the_engine_bounds() {
    let runs = over_seeds(SEEDS, run_seed);

    let mut max_ratio = (0.0f64, String::new());
    let mut max_z_filter = 0.0f64;
    let mut max_z = 0.0f64;
    let mut max_z_rest = 0.0f64;
    let mut max_mis_part = 0.0f64;
    for r in &runs {
        let seed = r.seed;
        let filter = part(&r.with, "filter");
        let stage1 = part(&r.with, "stage1");
        eprintln!(
            "stage 2 with stage-1 compensation (seed {seed}): z with the filter's sigma alone, then with stage 1's"
        );
        for (k, (name, est, sigma, truth)) in rows(&r.with, &r.truth).into_iter().enumerate() {
            let e = est - truth;
            let ratio = sigma / filter[k];
            eprintln!(
                "  {name:8} err {e:12.3e} sigma {sigma:10.3e} (filter {:10.3e} stage1 {:10.3e}, x{ratio:.3})  z {:6.2} -> {:6.2}",
                filter[k],
                stage1[k],
                e / filter[k],
                e / sigma
            );
            // The two parts add in variance.
            let sum = (filter[k].powi(2) + stage1[k].powi(2)).sqrt();
            assert!((sigma - sum).abs() <= 1e-12 * sigma, "seed {seed} {name}: {sigma} vs {sum}");
            if ratio > max_ratio.0 {
                max_ratio = (ratio, format!("seed {seed} {name}"));
            }
            max_z_filter = max_z_filter.max((e / filter[k]).abs());
            max_z = max_z.max((e / sigma).abs());
            assert!(e.abs() <= 3.0 * sigma, "seed {seed} {name}: error {e} beyond 3 sigma = {}", 3.0 * sigma);
        }
        // The leak explained: with the true record error c known to the
        // simulator, what is left of each error is the filter's own.
        let (c, c_sigma) = record_error(r.truth.accel_stage1.as_ref().unwrap(), &r.record);
        eprintln!(
            "  record error c / its sigma: {}",
            CONSIDER
                .iter()
                .zip(c.iter().zip(&c_sigma))
                .map(|(n, (c, s))| format!("{n} {:.2}", c / s))
                .collect::<Vec<_>>()
                .join(", ")
        );
        let sens: Vec<Vec<f64>> = CONSIDER.iter().map(|n| sensitivity(&r.with, n)).collect();
        // The record's bias error is not a consider parameter: stage 2 takes it
        // whole into its accelerometer bias state (a constant bias like the
        // turn-on bias), so what is left of an accel bias error is the filter's
        // own only once it is taken out too.
        let s1_truth = r.truth.accel_stage1.as_ref().unwrap();
        let record_bias_error: Vec<f64> = (0..3).map(|k| s1_truth.bias_m_s2[k] - r.record.bias_m_s2[k]).collect();
        eprintln!(
            "  record bias error / its sigma: {}",
            (0..3)
                .map(|k| format!("{:.2}", record_bias_error[k] / r.record.bias_sigma_m_s2[k]))
                .collect::<Vec<_>>()
                .join(", ")
        );
        let mut rest_z = Vec::new();
        for (k, (name, est, _, truth)) in rows(&r.with, &r.truth).into_iter().enumerate() {
            let sc: f64 = (0..9).map(|j| sens[j][k] * c[j]).sum();
            let bias_part =
                name.strip_prefix("accel_").and_then(|i| i.parse::<usize>().ok()).map_or(0.0, |i| record_bias_error[i]);
            let rest = est - truth + sc - bias_part;
            rest_z.push(format!("{name} {:.2}", rest / filter[k]));
            assert!(
                rest.abs() <= 3.0 * filter[k],
                "seed {seed} {name}: error {} + S c {sc} beyond 3 filter sigma {}",
                est - truth,
                3.0 * filter[k]
            );
            max_z_rest = max_z_rest.max((rest / filter[k]).abs());
        }
        eprintln!("  (error + S c) / filter sigma: {}", rest_z.join(", "));
        // The stage-1 part of a gyro misalignment's sigma is of the order of
        // the record's misalignment sigma (the accelerometers define the
        // frame the gyros are measured in).
        let max_c_mis = c_sigma[3..].iter().fold(0.0f64, |m, v| m.max(*v));
        for v in &stage1[9..15] {
            max_mis_part = max_mis_part.max(v / max_c_mis);
        }
        // The control: without it the accelerometer bias absorbs the stage-1
        // bias (about 5e-4 m/s^2, a hundred sigma), so the test above can fail.
        let worst = rows(&r.without, &r.truth)
            .iter()
            .filter(|r| r.0.starts_with("accel_"))
            .map(|r| ((r.1 - r.3) / r.2).abs())
            .fold(0.0f64, f64::max);
        eprintln!("  without stage-1 compensation: worst accel bias |z| {worst:.1}");
        assert!(worst > 10.0, "seed {seed}: {worst}");
        assert!(!r.without.run.contains_key("stage1_consider"));
    }
    eprintln!(
        "max |z| over seeds: filter sigma alone {max_z_filter:.2}, with stage 1's {max_z:.2}; (error + S c) / filter sigma {max_z_rest:.2}"
    );
    eprintln!(
        "largest inflation of a sigma by stage 1: x{:.3} ({}); gyro misalignment's stage-1 part up to {max_mis_part:.2} of the record's largest misalignment sigma",
        max_ratio.0, max_ratio.1
    );
    // Stage 1's 0.5-1 arcsec dominate the 0.14-0.20 arcsec the path alone
    // gives the gyro misalignments (measured x2.9 to x5.5, seeds 1-4; the
    // accel bias x1.5-2.5; gyro bias and scale factor under x1.11), yet the
    // stage-1 part stays of the order of the record's own misalignment
    // sigma (measured up to 0.93 of its largest).
    assert!((2.0..8.0).contains(&max_ratio.0), "inflation x{} ({})", max_ratio.0, max_ratio.1);
    assert!((0.3..1.5).contains(&max_mis_part), "{max_mis_part}");

    let seed1 = &runs[0];
    let (zero, shifted, again) = seed1.extra.as_ref().unwrap();
    // Deterministic: the same samples and record give the same bytes.
    assert_eq!(again.to_json_pretty(), seed1.with.to_json_pretty());
    // The consider analysis does not touch the filter: the same estimates,
    // bit for bit, whatever the record's sigmas; with zero sigmas the result's
    // sigmas are the filter's own (those the full run reports as its
    // `filter` part), bit for bit, and stage 1's part is zero.
    assert_eq!(estimates(zero), estimates(&seed1.with));
    let zero_sigmas: Vec<f64> = rows(zero, zero).iter().map(|r| r.2).collect();
    assert_eq!(zero_sigmas, part(&seed1.with, "filter"));
    assert_eq!(part(zero, "filter"), part(&seed1.with, "filter"));
    assert!(part(zero, "stage1").iter().all(|v| *v == 0.0));

    // The sensitivity is the estimates' real response: moving the applied
    // record by d moves the estimates by S d (same samples, same noise).
    let (s_mis, s_sf) = (sensitivity(&seed1.with, "Ma_zx"), sensitivity(&seed1.with, "dka_y"));
    let (e0, e1) = (estimates(&seed1.with), estimates(shifted));
    let sig = part(&seed1.with, "filter");
    let mut checked = 0;
    for (k, (name, ..)) in rows(&seed1.with, &seed1.truth).iter().enumerate() {
        let predicted = s_mis[k] * SHIFT_MIS_ARCSEC + s_sf[k] * SHIFT_SF_PPM;
        let moved = e1[k] - e0[k];
        eprintln!(
            "  record moved: {name:8} estimate moved {moved:12.4e}, predicted {predicted:12.4e} (sigma {:10.3e})",
            sig[k]
        );
        // Within 10% of the prediction, or 2% of a sigma where it is small.
        assert!(
            (moved - predicted).abs() <= 0.1 * predicted.abs() + 0.02 * sig[k],
            "{name}: moved {moved} vs predicted {predicted}"
        );
        if predicted.abs() > sig[k] {
            checked += 1;
        }
    }
    // The shifts (3 arcsec, 3 ppm) move some estimates by more than a sigma.
    assert!(checked >= 2, "only {checked} estimates moved by more than a sigma");
}
