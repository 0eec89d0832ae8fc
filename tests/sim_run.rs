#![allow(clippy::field_reassign_with_default, clippy::needless_range_loop)]
//! `station::simrun::simulate` on the configured paths.

use station::config::{Config, TableKind};
use station::path::default_operator_path;
use station::simrun::{simulate, truth};
use station_drivers::imu::status;

#[test]
fn default_path_runs_offline_with_truth_and_dwells() {
    let cfg = Config::default();
    let mut n = 0u64;
    let mut prev: Option<station_drivers::imu::Sample> = None;
    let mut turning = 0u64;
    let run = simulate(&cfg, &mut |s| {
        if let Some(p) = prev {
            assert_eq!(s.seq, p.seq.wrapping_add(1));
            assert_eq!(s.t_us.wrapping_sub(p.t_us), 500);
        }
        assert_eq!(s.status, status::NOMINAL);
        // 20 deg/s is 80 pulses per sample; dither alone is up to ~230.
        if s.gyro_counts.iter().map(|c| c.abs()).sum::<i32>() > 600 {
            turning += 1;
        }
        prev = Some(*s);
        n += 1;
    })
    .unwrap();
    assert_eq!(n, run.samples);
    assert_eq!(run.dropped_samples, 0);
    assert!(run.duration_s > 600.0 && run.duration_s < 1800.0, "{}", run.duration_s);
    assert_eq!(run.samples, (run.duration_s * 2000.0).ceil() as u64);
    assert!(turning > 0);
    assert_eq!(run.steps.len(), cfg.path.steps.len());
    let g = run.truth.gyro.as_ref().unwrap();
    assert_eq!(g.scale_factor_ppm, [100.0, 50.0, 100.0]);
    assert_eq!(g.misalignment_arcsec.zy, 141.09);
    assert_eq!(run.truth.accel.as_ref().unwrap().bias_m_s2, [1e-4; 3]);
    assert_eq!(run.truth.schema, "station.result/1");
    // The alignment dwell plus, per step, a settle and one dwell per turn.
    let want: usize = 1 + cfg.path.steps.iter().map(|s| 1 + s.turns.len()).sum::<usize>();
    assert_eq!(run.dwells.len(), want);
    let d = &run.dwells[1];
    assert_eq!((d.inner_deg, d.outer_deg), (Some(0.0), Some(0.0)));
    // Each step's settle dwell reports the step's angles, in [0, 360).
    for (i, step) in cfg.path.steps.iter().enumerate() {
        let settle = run.dwells.iter().find(|d| d.step == Some(i)).unwrap();
        let wrap = |v: Option<f64>| v.map(|a| a.rem_euclid(360.0));
        assert_eq!(settle.inner_deg, wrap(step.inner_deg), "step {i}");
        assert_eq!(settle.outer_deg, wrap(step.outer_deg), "step {i}");
    }
    // A negative angle is reported modulo 360.
    let mut c2 = cfg.clone();
    c2.path.steps.truncate(1);
    c2.path.steps[0].inner_deg = Some(-90.0);
    c2.path.steps[0].turns.truncate(1);
    let r2 = simulate(&c2, &mut |_| {}).unwrap();
    assert_eq!(r2.dwells[1].inner_deg, Some(270.0));
    assert_eq!(truth(&cfg), run.truth);
}

#[test]
fn stage1_gyros_off_and_operator_paths_run() {
    let mut cfg = Config::default();
    cfg.sim.gyros_on = false;
    cfg.sim.rigid_mount = true;
    cfg.sim.accel = station_drivers::sim::SimAccelConfig::stage1_example();
    cfg.path.steps.truncate(1);
    let mut zero = true;
    let run = simulate(&cfg, &mut |s| zero &= s.gyro_counts == [0; 3] && s.status == status::ACCELS_VALID).unwrap();
    assert!(zero);
    assert_eq!(run.truth.accel_stage1.as_ref().unwrap().scale_factor_ppm, cfg.sim.accel.scale_factor_ppm);

    let mut cfg = Config::default();
    cfg.table.kind = TableKind::None;
    cfg.path = default_operator_path();
    cfg.path.steps.truncate(2);
    let mut count = 0u64;
    let run = simulate(&cfg, &mut |_| count += 1).unwrap();
    assert_eq!(count, run.samples);
    assert!(run.dwells.iter().all(|d| d.up_body.is_some() && d.inner_deg.is_none()));
}

#[test]
fn same_seed_same_run_and_dropped_samples_are_counted() {
    let mut cfg = Config::default();
    cfg.path.steps.truncate(1);
    cfg.sim.faults.drop_probability = 0.01;
    let collect = |cfg: &Config| {
        let mut v = Vec::new();
        let run = simulate(cfg, &mut |s| v.push(*s)).unwrap();
        (v, run)
    };
    let (a, ra) = collect(&cfg);
    let (b, _) = collect(&cfg);
    assert_eq!(a, b);
    // Lost samples show as seq gaps, exactly as many as injected.
    let gaps: u64 = a.windows(2).map(|w| (w[1].seq.wrapping_sub(w[0].seq) as u64) - 1).sum();
    assert!(ra.dropped_samples > 100);
    assert_eq!(gaps + (a[0].seq as u64), ra.dropped_samples);
    assert_eq!(a.len() as u64 + ra.dropped_samples, ra.samples);
    cfg.sim.seed = 7;
    let (c, _) = collect(&cfg);
    assert_ne!(a, c);
}

#[test]
fn bad_sim_config_is_refused_with_the_key() {
    let mut cfg = Config::default();
    cfg.sim.dither.frequency_hz[1] = 700.0;
    let err = simulate(&cfg, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("sim.dither.frequency_hz[1]"), "{err}");
    let e = Config::from_toml_str("[sim.gyro]\nbias = 1\n", std::path::Path::new("t.toml")).unwrap_err();
    assert!(e.to_string().contains("bias"), "{e}");
}
