//! Stage 1 end to end on the simulator: rigid mount, gyros off, the
//! table's own attitude error (2 arcsec rms), realistic accelerometer noise.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use station::config::Config;
use station::result::Misalignment;
use station::simrun::{lay_out, simulate};
use station::stage1::{self, Stage1Outcome};
use station_drivers::imu::{status, Sample};

fn stage1_cfg(seed: u64) -> Config {
    let mut cfg = stage1::sim_config(&Config::default());
    cfg.sim.seed = seed;
    // A different unit every seed.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xacce1);
    let a = &mut cfg.sim.accel;
    a.bias_m_s2 = [0; 3].map(|_| rng.random_range(-1e-3..1e-3));
    a.scale_factor_ppm = [0; 3].map(|_| rng.random_range(-200.0..200.0));
    let mut m = || rng.random_range(-60.0..60.0);
    // Lower-triangular: the accelerometers define the body frame.
    a.misalignment_arcsec.yx = m();
    a.misalignment_arcsec.zx = m();
    a.misalignment_arcsec.zy = m();
    cfg
}

/// Streaming: the dwells are laid out first (no samples), then the
/// simulated samples go straight into the accumulator.
fn run(cfg: &Config) -> Stage1Outcome {
    let (_, dwells, _, _) = lay_out(cfg).expect("lay out");
    let positions = stage1::positions_from_dwells(&dwells);
    assert_eq!(positions.len(), cfg.stage1.positions.len());
    let mut a = stage1::Stage1Accumulator::new(cfg, positions).expect("accumulator");
    let mut gyro_valid = 0u64;
    let sim = simulate(cfg, &mut |s: &Sample| {
        gyro_valid += u64::from(s.status & status::GYROS_VALID != 0);
        a.push(s);
    })
    .expect("simulate");
    assert_eq!(stage1::positions_from_dwells(&sim.dwells), stage1::positions_from_dwells(&dwells));
    assert_eq!(gyro_valid, 0, "gyros are off in stage 1");
    a.finish(cfg).expect("stage 1 fit")
}

#[test]
fn table_reported_attitudes_follow_the_mount_convention() {
    let mut cfg = stage1_cfg(1);
    cfg.stage1.dwell_s = 5.0;
    cfg.stage1.skip_s = 1.0;
    let sim = simulate(&cfg, &mut |_| {}).unwrap();
    let positions = stage1::positions_from_dwells(&sim.dwells);
    let nominal = stage1::nominal_attitudes(&cfg.stage1, &cfg.table);
    assert_eq!(positions.len(), nominal.len());
    for (p, c) in positions.iter().zip(&nominal) {
        assert!((p.c_b_n() - c).norm() < 1e-9, "{}: {:?} vs {c}", p.label, p.c_b_n());
    }
}

#[test]
fn ten_seeds_recover_bias_scale_factor_and_misalignment() {
    // Two threads: the machine has two cores.
    let results: Vec<(u64, Config, Stage1Outcome)> = std::thread::scope(|sc| {
        let hs: Vec<_> = [0u64, 1]
            .map(|t| {
                sc.spawn(move || {
                    (1..=10u64)
                        .filter(|s| s % 2 == t)
                        .map(|seed| {
                            let cfg = stage1_cfg(seed);
                            let out = run(&cfg);
                            (seed, cfg, out)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .into_iter()
            .collect();
        hs.into_iter().flat_map(|h| h.join().expect("seed thread")).collect()
    });
    let mut worst = [0.0f64; 3];
    let mut worst_z = 0.0f64;
    // Sums of (error / sigma)^2 and counts per family: bias, sf, misalignment.
    let mut z2 = [(0.0f64, 0usize); 3];
    for (seed, cfg, out) in &results {
        let a = &cfg.sim.accel;
        let r = &out.result;
        assert_eq!(out.used, 24, "seed {seed}: {:?}", out.positions.iter().filter(|p| !p.used).collect::<Vec<_>>());
        for j in 0..3 {
            let e = r.bias_m_s2[j] - a.bias_m_s2[j];
            let s = r.bias_sigma_m_s2[j];
            assert!(e.abs() < 2e-5 && e.abs() < 3.0 * s, "seed {seed} bias {j}: err {e:e} sigma {s:e}");
            worst[0] = worst[0].max(e.abs());
            worst_z = worst_z.max(e.abs() / s);
            z2[0] = (z2[0].0 + (e / s).powi(2), z2[0].1 + 1);
            let e = r.scale_factor_ppm[j] - a.scale_factor_ppm[j];
            let s = r.scale_factor_sigma_ppm[j];
            assert!(e.abs() < 5.0 && e.abs() < 3.0 * s, "seed {seed} sf {j}: err {e} sigma {s}");
            worst[1] = worst[1].max(e.abs());
            worst_z = worst_z.max(e.abs() / s);
            z2[1] = (z2[1].0 + (e / s).powi(2), z2[1].1 + 1);
        }
        let est = r.misalignment_arcsec.to_array();
        let sig = r.misalignment_sigma_arcsec.to_array();
        let tru = a.misalignment_arcsec.full_array();
        for k in 0..6 {
            let e = est[k] - tru[k];
            assert!(
                e.abs() < 3.0 && e.abs() < 3.0 * sig[k],
                "seed {seed} mis {}: err {e} sigma {}",
                Misalignment::KEYS[k],
                sig[k]
            );
            worst[2] = worst[2].max(e.abs());
            worst_z = worst_z.max(e.abs() / sig[k]);
            z2[2] = (z2[2].0 + (e / sig[k]).powi(2), z2[2].1 + 1);
        }
        // The fit sees the table's own error in its residuals.
        assert!(
            out.table_sigma_arcsec > 0.5 && out.table_sigma_arcsec < 6.0,
            "seed {seed}: {}",
            out.table_sigma_arcsec
        );
    }
    eprintln!(
        "stage 1, 10 seeds: worst |error| bias {:.2e} m/s^2, sf {:.2} ppm, misalignment {:.2} arcsec; worst |error|/sigma {:.2}",
        worst[0], worst[1], worst[2], worst_z
    );
    // The sigmas are not optimistic. (They are conservative for the
    // misalignment, rms about 0.5: the simulated table's attitude error is a
    // smooth function of the angles, which the up/down, four-heading design
    // largely cancels, while the fit treats each position's tilt as
    // independent, since a real table's error structure is not known.)
    for (name, (sum, n)) in ["bias", "scale factor", "misalignment"].iter().zip(z2) {
        let rms = (sum / n as f64).sqrt();
        eprintln!("  Monte Carlo {name}: rms(error / sigma) = {rms:.2} over {n} values");
        assert!(rms < 1.5, "{name}: the errors are {rms:.2} times the reported sigmas (rms over {n} values)");
    }
}

#[test]
fn a_table_fault_on_the_simulator_is_refused_by_name() {
    let mut cfg = stage1_cfg(3);
    cfg.stage1.dwell_s = 15.0;
    let (_, dwells, _, _) = lay_out(&stage1::sim_config(&cfg)).unwrap();
    let mut positions = stage1::positions_from_dwells(&dwells);
    // The table reports position 7 but stopped 0.03 deg short of it (about the inner axis).
    let c = positions[6].c_b_n();
    let bad = nalgebra::Rotation3::new(nalgebra::Vector3::new(0.0, 0.03f64.to_radians(), 0.0)).into_inner() * c;
    positions[6].c_b_n = [0, 1, 2].map(|r| [0, 1, 2].map(|k| bad[(r, k)]));
    // Recorded positions survive the sidecar round trip.
    let mut extra = std::collections::BTreeMap::new();
    extra.insert(stage1::SIDECAR_KEY.to_string(), stage1::positions_to_sidecar(&positions));
    let positions = stage1::positions_from_sidecar(&extra).unwrap();
    let scfg = stage1::sim_config(&cfg);
    let mut a = stage1::Stage1Accumulator::new(&scfg, positions).unwrap();
    simulate(&scfg, &mut |s| a.push(s)).unwrap();
    let err = a.finish(&scfg).expect_err("a wrong reported attitude must not be used");
    let msg = err.to_string();
    assert!(msg.contains("P07") && msg.contains("outlier") && msg.contains("re-measure"), "{msg}");
    // And the clean run of the same unit goes through end to end.
    let (out, sim, _) = stage1::run_simulated(&cfg).unwrap();
    assert_eq!(out.used, 24);
    let truth = sim.truth.accel_stage1.unwrap();
    for j in 0..3 {
        assert!((out.result.bias_m_s2[j] - truth.bias_m_s2[j]).abs() < 3.0 * out.result.bias_sigma_m_s2[j]);
    }
}
