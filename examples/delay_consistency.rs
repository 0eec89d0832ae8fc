//! Why is the extended model's accelerometer delay sigma conservative on the
//! lab path (issue 13: rms(error/sigma) 0.54 over 10 seeds)? Runs the
//! issue's unit (tests/accel_extended.rs) on the lab path with the
//! extended model, in variants of the filter and the simulator, and prints
//! per variant the delay's rms(error/sigma), its mean sigma and rms error,
//! and the same for the gyro scale factor (observed by the same turns).
//!
//! `cargo run --release --example delay_consistency [SEEDS] [VARIANT...]`
//! (SEEDS: a count, seeds 1..=N, or a range FIRST-LAST; default 10 seeds,
//! every variant).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use rand::{RngExt, SeedableRng};
use station::config::{Config, TableKind};
use station::engine::{calibrate, FilterModel};
use station::simrun::simulate;
use station_drivers::sim::{LowerMisalignmentArcsec, SimAccelConfig};

fn accel_unit(seed: u64) -> SimAccelConfig {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_acce);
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
        let v = nalgebra::Vector3::new(signed(0.2, 1.0), signed(0.2, 1.0), signed(0.2, 1.0)).normalize()
            * signed(0.01, 0.02).abs();
        [v[0], v[1], v[2]]
    };
    let (lever_arm_y_m, lever_arm_z_m) = (arm(), arm());
    SimAccelConfig {
        scale_factor_ppm: sf,
        misalignment_arcsec: mis,
        lever_arm_y_m,
        lever_arm_z_m,
        time_delay_s: 2.0e-4,
        ..SimAccelConfig::default()
    }
}

fn base(seed: u64) -> Config {
    let mut cfg = Config::default();
    cfg.sim.seed = seed;
    cfg.sim.gyro.arw_deg_rth = 0.002;
    cfg.sim.accel = accel_unit(seed);
    cfg.sim.accel.vrw_ug_rthz = 10.0;
    cfg.sim.dither.amplitude_arcsec = [150.0; 3];
    cfg.sim.dither.frequency_hz = [380.0, 420.0, 460.0];
    cfg.sim.absorber.deflection_arcsec_per_g = 60.0;
    cfg.sim.absorber.vibration_rms_arcsec = 2.0;
    cfg.imu.arw_deg_rth = 0.002;
    cfg.imu.vrw_ug_rthz = 10.0;
    cfg.filter.model = FilterModel::Extended;
    cfg
}

type Variant = (&'static str, fn(&mut Config));

const VARIANTS: [Variant; 15] = [
    ("default", |_| {}),
    ("passes 3", |c| c.filter.passes = 3),
    ("zupt sigma 1.5e-4 m/s", |c| c.filter.zupt_sigma_m_s = 1.5e-4),
    ("no absorber sway", |c| c.sim.absorber.vibration_rms_arcsec = 0.0),
    ("no noise", |c| {
        c.sim.gyro.arw_deg_rth = 0.0;
        c.sim.accel.vrw_ug_rthz = 0.0;
    }),
    ("kf 50 Hz", |c| c.filter.kf_rate_hz = 50.0),
    ("true delay 0", |c| c.sim.accel.time_delay_s = 0.0),
    ("no sway, no noise", |c| {
        c.sim.absorber.vibration_rms_arcsec = 0.0;
        c.sim.gyro.arw_deg_rth = 0.0;
        c.sim.accel.vrw_ug_rthz = 0.0;
    }),
    ("arw only", |c| c.sim.accel.vrw_ug_rthz = 0.0),
    ("vrw only", |c| c.sim.gyro.arw_deg_rth = 0.0),
    ("no sway, arw only", |c| {
        c.sim.absorber.vibration_rms_arcsec = 0.0;
        c.sim.accel.vrw_ug_rthz = 0.0;
    }),
    ("no sway, vrw only", |c| {
        c.sim.absorber.vibration_rms_arcsec = 0.0;
        c.sim.gyro.arw_deg_rth = 0.0;
    }),
    ("sway 0.5 arcsec", |c| c.sim.absorber.vibration_rms_arcsec = 0.5),
    ("sway 8 arcsec", |c| c.sim.absorber.vibration_rms_arcsec = 8.0),
    ("field path", |c| {
        c.table.kind = TableKind::None;
        c.path = station::path::PathPreset::Field.path();
    }),
];

struct Seed {
    seed: u64,
    tau_err_s: f64,
    tau_sigma_s: f64,
    sf_z: Vec<f64>,
}

fn run(cfg: &Config) -> Seed {
    let mut samples = Vec::new();
    let sim = simulate(cfg, &mut |s| samples.push(*s)).expect("simulate");
    let est =
        calibrate(&cfg.engine(), None, cfg.filter.passes, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {})
            .expect("calibrate");
    let x = est.accel.as_ref().unwrap().extended.clone().unwrap();
    let g = est.gyro.as_ref().unwrap();
    let tg = sim.truth.gyro.as_ref().unwrap();
    Seed {
        seed: cfg.sim.seed,
        tau_err_s: x.time_delay_s - cfg.sim.accel.time_delay_s,
        tau_sigma_s: x.time_delay_sigma_s,
        sf_z: (0..3).map(|k| (g.scale_factor_ppm[k] - tg.scale_factor_ppm[k]) / g.scale_factor_sigma_ppm[k]).collect(),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    // SEEDS: a count (1..=N) or a range FIRST-LAST.
    let (first_seed, seeds): (u64, u64) = match args.first().map(|s| s.split_once('-')) {
        Some(Some((a, b))) => (a.parse().unwrap_or(1), b.parse().unwrap_or(10)),
        Some(None) => (1, args[0].parse().unwrap_or(10)),
        None => (1, 10),
    };
    let wanted: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    println!("lab path unless named, extended model, seeds {first_seed}-{seeds}");
    println!("{:24} {:>10} {:>12} {:>12} {:>10}", "variant", "tau rms z", "sigma us", "rms err us", "dk rms z");
    for (name, apply) in VARIANTS.iter() {
        if !wanted.is_empty() && !wanted.iter().any(|w| name.contains(w)) {
            continue;
        }
        let next = AtomicU64::new(first_seed);
        let out = Mutex::new(Vec::new());
        std::thread::scope(|sc| {
            for _ in 0..2 {
                sc.spawn(|| loop {
                    let seed = next.fetch_add(1, Ordering::SeqCst);
                    if seed > seeds {
                        break;
                    }
                    let mut cfg = base(seed);
                    apply(&mut cfg);
                    let r = run(&cfg);
                    out.lock().unwrap().push(r);
                });
            }
        });
        let mut v = out.into_inner().unwrap();
        v.sort_by_key(|s| s.seed);
        let n = v.len() as f64;
        let rms = |f: &dyn Fn(&Seed) -> f64| (v.iter().map(|s| f(s).powi(2)).sum::<f64>() / n).sqrt();
        let tau_z = rms(&|s| s.tau_err_s / s.tau_sigma_s);
        let sigma = v.iter().map(|s| s.tau_sigma_s).sum::<f64>() / n;
        let err = rms(&|s| s.tau_err_s);
        let sf: Vec<f64> = v.iter().flat_map(|s| s.sf_z.iter().copied()).collect();
        let sf_z = (sf.iter().map(|z| z * z).sum::<f64>() / sf.len() as f64).sqrt();
        println!("{name:24} {tau_z:>10.3} {:>12.3} {:>12.3} {sf_z:>10.3}", sigma * 1e6, err * 1e6);
        let zs: Vec<String> = v.iter().map(|s| format!("{}:{:+.2}", s.seed, s.tau_err_s / s.tau_sigma_s)).collect();
        println!("    delay error/sigma by seed: {}", zs.join(" "));
    }
}
