//! The engine front-end on simulated data: dither 150 arcsec at
//! 380/420/460 Hz, absorbers, the default table path's first step.

use station::config::Config;
use station::engine::frontend::{FrontEnd, NavIncrement};
use station::simrun::simulate;
use station::stage1;
use station_drivers::sim::SimAccelConfig;

/// The first two steps of the lab layout with 15 s dwells: z up and the
/// x-y diagonal up, half turns about the vertical.
fn short_path(cfg: &mut Config) {
    cfg.path = station::path::table_path(15.0, 3780.0, 2, 60.0);
    cfg.path.steps.truncate(2);
}

fn run(cfg: &Config, s1: Option<&station::result::AccelStage1Result>) -> (Vec<NavIncrement>, station::simrun::SimRun) {
    let mut fe = FrontEnd::new(&cfg.engine(), s1).unwrap();
    let mut out = Vec::new();
    let sim = simulate(cfg, &mut |s| fe.push(s, &mut out)).unwrap();
    fe.flush(&mut out);
    (out, sim)
}

#[test]
fn dwells_found_match_the_paths() {
    let mut cfg = Config::default();
    short_path(&mut cfg);
    assert_eq!(cfg.sim.dither.amplitude_arcsec, [150.0; 3]);
    assert_eq!(cfg.sim.dither.frequency_hz, [380.0, 420.0, 460.0]);
    let (out, sim) = run(&cfg, None);
    let in_dwell = |a: f64, b: f64, m: f64| sim.dwells.iter().any(|d| a >= d.t_start_s + m && b <= d.t_end_s - m);
    let (mut inner, mut inner_still, mut moving) = (0, 0, 0);
    for o in &out {
        let (a, b) = (o.t_s - o.dt_s, o.t_s);
        if in_dwell(a, b, 1.0) {
            inner += 1;
            inner_still += usize::from(o.still);
        }
        // Outside every dwell (with the FIR's few ms of smear): the table moves.
        if !in_dwell(a, b, -0.02) {
            moving += 1;
            assert!(!o.still, "increment at {b:.3} s is in a turn but called still");
        }
    }
    assert!(moving > 1000, "{moving} increments in turns");
    // Every dwell's interior is found still (the absorbers vibrate 2 arcsec rms).
    assert_eq!(inner_still, inner, "{inner_still} of {inner} dwell increments still");
}

#[test]
fn stripped_rate_noise_is_the_angle_random_walk() {
    // Rigid mount (no absorber vibration) so that ARW is what remains.
    let mut cfg = Config::default();
    short_path(&mut cfg);
    cfg.sim.rigid_mount = true;
    let (out, sim) = run(&cfg, None);
    let d = &sim.dwells[0];
    let dwell: Vec<_> = out.iter().filter(|o| o.t_s > d.t_start_s + 2.0 && o.t_s < d.t_end_s - 2.0).collect();
    // Angle over 4 s blocks, per axis, minus the mean (Earth rate and bias).
    let block = 800;
    let arw_arcsec = cfg.sim.gyro.arw_deg_rth * 60.0 * (block as f64 / 200.0).sqrt();
    let mut worst = 0.0f64;
    for i in 0..3 {
        let blocks: Vec<f64> = dwell
            .chunks_exact(block)
            .map(|c| c.iter().map(|o| o.dtheta_rad[i]).sum::<f64>().to_degrees() * 3600.0)
            .collect();
        let n = blocks.len() as f64;
        let mean = blocks.iter().sum::<f64>() / n;
        let sd = (blocks.iter().map(|b| (b - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let ratio = sd / arw_arcsec;
        worst = worst.max((ratio - 1.0).abs());
        eprintln!(
            "axis {i}: stripped angle noise {sd:.3} arcsec per 4 s, ARW predicts {arw_arcsec:.3} (ratio {ratio:.2})"
        );
        // 28 blocks: the sample sd scatters ~14%; quantisation adds a little.
        assert!(ratio > 0.6 && ratio < 1.45, "axis {i}: {sd:.3} arcsec per 4 s vs ARW {arw_arcsec:.3}");
    }
    // Undamped dither would be ~100 arcsec in a single 5 ms increment.
    let inc_max = dwell.iter().map(|o| o.dtheta_rad.amax().to_degrees() * 3600.0).fold(0.0, f64::max);
    assert!(inc_max < 2.0, "largest still increment {inc_max} arcsec");
    assert!(worst < 0.45);
}

#[test]
fn stage1_parameters_applied_in_stage2_remove_the_accelerometer_errors() {
    // Stage 1 on the simulated table ...
    let mut s1cfg = stage1::sim_config(&Config::default());
    s1cfg.sim.accel = SimAccelConfig::stage1_example();
    s1cfg.stage1.dwell_s = 30.0;
    let (_, dwells, _, _) = station::simrun::lay_out(&s1cfg).unwrap();
    let mut acc = stage1::Stage1Accumulator::new(&s1cfg, stage1::positions_from_dwells(&dwells)).unwrap();
    simulate(&s1cfg, &mut |s| acc.push(s)).unwrap();
    let s1 = acc.finish(&s1cfg).unwrap().result;
    // ... then stage 2 on the same unit (absorbers, gyros on), no turn-on shift.
    let mut cfg = Config::default();
    short_path(&mut cfg);
    cfg.sim.accel = SimAccelConfig::stage1_example();
    cfg.sim.accel.turn_on_bias_m_s2 = [0.0; 3];
    let g = stage1::site_gravity_m_s2(&cfg.site);
    let magnitude_error = |s1: Option<&station::result::AccelStage1Result>| {
        let (out, sim) = run(&cfg, s1);
        // |f| does not depend on the absorbers' unknown tilt.
        sim.dwells
            .iter()
            .filter(|d| d.t_end_s - d.t_start_s > 20.0)
            .map(|d| {
                let (dv, dt) = out
                    .iter()
                    .filter(|o| o.still && o.t_s > d.t_start_s + 1.0 && o.t_s < d.t_end_s)
                    .fold((nalgebra::Vector3::zeros(), 0.0), |(v, t), o| (v + o.dv_m_s, t + o.dt_s));
                ((dv / dt).norm() - g).abs()
            })
            .fold(0.0, f64::max)
    };
    let raw = magnitude_error(None);
    let compensated = magnitude_error(Some(&s1));
    eprintln!("dwell |f| - g: raw {raw:.2e}, with stage-1 compensation {compensated:.2e} m/s^2");
    assert!(raw > 2e-4, "uncompensated |f| error {raw:e}");
    assert!(compensated < 4e-5, "compensated |f| error {compensated:e} (raw {raw:e})");
}
