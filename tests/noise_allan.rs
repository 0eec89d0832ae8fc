#![allow(clippy::needless_range_loop)]
//! `station::noise` on simulated static records: the Allan-variance terms
//! against the simulator's truth over seeds (issue 14).
//!
//! The simulated unit is the default one (ARW 0.002 deg/sqrt(h), VRW 10
//! ug/sqrt(Hz), 150 arcsec dither, absorbers with 2 arcsec of vibration,
//! 0.9 arcsec pulses), a 30-minute record of it still on the table, in two
//! versions:
//!
//! - as it is (no bias instability): ARW within 20 %, VRW within 10 %;
//! - with flicker bias noise added (gyro B = 0.07 deg/h, accelerometer
//!   B = 5 ug): both bias instabilities within a factor of 1.5, VRW within
//!   10 %. Here the gyro's flicker floor (0.046 deg/h) overtakes the ARW at
//!   7 s, so 30 minutes leave the ARW only 1-7 s to show in: it is
//!   reported with its (wider) interval, and only the interval is checked.
//!   No single B lets a 30-minute record give both within those limits:
//!   below about 0.05 deg/h the floor is too short to read B within 1.5x,
//!   above it the ARW has too little room (docs/noise.md).
//!
//! 99 % intervals: up to 12 quantity-axes are checked at once, each must
//! cover its truth in 9 of 10 seeds; at 95 % a perfectly calibrated interval
//! would fail that somewhere two times in three.

use station::config::Config;
use station::noise::{Estimate, NoiseAnalysis, NoiseRecorder};
use station::simrun::simulate;

const ARW_DEG_RTH: f64 = 0.002;
const VRW_UG_RTHZ: f64 = 10.0;
const GYRO_B_DEG_H: f64 = 0.07;
const ACCEL_B_UG: f64 = 5.0;
const SEEDS: u64 = 10;

fn static_config(seed: u64, minutes: f64, gyro_b_deg_h: f64, accel_b_ug: f64) -> Config {
    let text = format!(
        "[path]\nname = \"static\"\nalign_s = 60\n[[path.steps]]\nname = \"still\"\nsettle_s = {}\n\
         [sim]\nseed = {seed}\n[sim.gyro]\nflicker_bias_deg_h = {gyro_b_deg_h}\n\
         [sim.accel]\nflicker_bias_ug = {accel_b_ug}\n\
         [noise]\nconfidence = 0.99\nbootstrap_runs = 400\n",
        minutes * 60.0 - 60.0
    );
    Config::from_toml_str(&text, std::path::Path::new("noise_allan.rs")).unwrap()
}

fn analyse(seed: u64, gyro_b_deg_h: f64, accel_b_ug: f64) -> NoiseAnalysis {
    let cfg = static_config(seed, 30.0, gyro_b_deg_h, accel_b_ug);
    assert_eq!(cfg.sim.gyro.arw_deg_rth, ARW_DEG_RTH);
    assert_eq!(cfg.sim.accel.vrw_ug_rthz, VRW_UG_RTHZ);
    let mut rec = NoiseRecorder::new(&cfg).unwrap();
    simulate(&cfg, &mut |s| rec.push(s)).unwrap();
    rec.finish().unwrap()
}

/// One quantity to check: its name, how to read it, its truth, whether its
/// accuracy is asserted (or only its interval), and the widest 99 %
/// interval (high / low) that still says something.
struct Check {
    name: &'static str,
    read: fn(&NoiseAnalysis) -> Estimate,
    truth: f64,
    accuracy: Option<fn(f64) -> bool>,
    max_width: f64,
}

fn check_seeds(label: &str, gyro_b_deg_h: f64, accel_b_ug: f64, checks: &[Check]) {
    let results: Vec<(u64, NoiseAnalysis)> =
        (1..=SEEDS).map(|seed| (seed, analyse(seed, gyro_b_deg_h, accel_b_ug))).collect();
    let mut failures = Vec::new();
    eprintln!("{label}: seed, quantity, per axis: estimate / truth [99 % interval / truth]");
    let mut covered = vec![[0u32; 3]; checks.len()];
    let mut worst = vec![1.0f64; checks.len()];
    for (seed, n) in &results {
        assert!(n.still_s > 1790.0, "the whole record is still: {}", n.still_s);
        assert!(n.gyro_rate_random_walk_deg_h_rth().is_none(), "30 min is too short to fit the rate random walk");
        for (q, c) in checks.iter().enumerate() {
            let e = (c.read)(n);
            let mut line = format!("{label} {seed:3}  {:28}", c.name);
            for a in 0..3 {
                let ratio = e.value[a] / c.truth;
                let (lo, hi) = e.interval[a];
                line += &format!(
                    "  {ratio:.3} [{:.3}, {}]",
                    lo / c.truth,
                    hi.map_or("inf".into(), |h| format!("{:.3}", h / c.truth))
                );
                worst[q] = worst[q].max(ratio.max(1.0 / ratio));
                if let Some(ok) = c.accuracy {
                    if !ok(ratio) {
                        failures.push(format!("{label} seed {seed} {} axis {a}: {ratio:.3} of the truth", c.name));
                    }
                }
                match hi {
                    Some(h) if h / lo.max(1e-300) < c.max_width => {}
                    _ => failures.push(format!(
                        "{label} seed {seed} {} axis {a}: interval [{lo}, {hi:?}] wider than {}x",
                        c.name, c.max_width
                    )),
                }
                if e.covers(a, c.truth) {
                    covered[q][a] += 1;
                }
            }
            eprintln!("{line}");
        }
    }
    for (q, c) in checks.iter().enumerate() {
        eprintln!(
            "{label} {}: worst factor from the truth {:.3}{}; the interval covers it in {:?} of {SEEDS} seeds (x, y, z)",
            c.name,
            worst[q],
            if c.accuracy.is_some() { "" } else { " (accuracy not asserted)" },
            covered[q]
        );
        for a in 0..3 {
            if covered[q][a] < 9 {
                failures.push(format!(
                    "{label} {} axis {a}: the interval covers the truth in {} of {SEEDS} seeds",
                    c.name, covered[q][a]
                ));
            }
        }
    }
    let bounded: Vec<[f64; 3]> = results.iter().map(|(_, n)| n.gyro_bounded_angle_noise_arcsec()).collect();
    eprintln!(
        "{label} gyro bounded angle noise (plain curve; vibration 2 arcsec rms + 0.9 arcsec pulses): {bounded:.2?}"
    );
    for b in bounded.iter().flatten() {
        // sqrt(2^2 + 0.9^2/12) = 2.02 arcsec.
        if !(1.8..2.3).contains(b) {
            failures.push(format!("{label}: bounded angle noise {b:.2} arcsec is not the absorbers' 2 arcsec"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn arw(n: &NoiseAnalysis) -> Estimate {
    n.arw_deg_rth()
}
fn vrw(n: &NoiseAnalysis) -> Estimate {
    n.vrw_ug_rthz()
}
fn gyro_b(n: &NoiseAnalysis) -> Estimate {
    n.gyro_bias_instability_deg_h()
}
fn accel_b(n: &NoiseAnalysis) -> Estimate {
    n.accel_bias_instability_ug()
}

#[test]
fn thirty_minutes_still_recover_arw_and_vrw_over_ten_seeds() {
    check_seeds(
        "default unit",
        0.0,
        0.0,
        &[
            Check {
                name: "arw_deg_rth",
                read: arw,
                truth: ARW_DEG_RTH,
                accuracy: Some(|r| (r - 1.0).abs() < 0.20),
                max_width: 1.5,
            },
            Check {
                name: "vrw_ug_rthz",
                read: vrw,
                truth: VRW_UG_RTHZ,
                accuracy: Some(|r| (r - 1.0).abs() < 0.10),
                max_width: 1.3,
            },
        ],
    );
}

#[test]
fn thirty_minutes_still_recover_a_simulated_bias_instability_over_ten_seeds() {
    let within_1_5 = |r: f64| (1.0 / 1.5..=1.5).contains(&r);
    check_seeds(
        "with flicker",
        GYRO_B_DEG_H,
        ACCEL_B_UG,
        &[
            Check {
                name: "gyro_bias_instability_deg_h",
                read: gyro_b,
                truth: GYRO_B_DEG_H,
                accuracy: Some(within_1_5),
                max_width: 4.0,
            },
            Check {
                name: "accel_bias_instability_ug",
                read: accel_b,
                truth: ACCEL_B_UG,
                accuracy: Some(within_1_5),
                max_width: 4.0,
            },
            Check {
                name: "vrw_ug_rthz",
                read: vrw,
                truth: VRW_UG_RTHZ,
                accuracy: Some(|r| (r - 1.0).abs() < 0.10),
                max_width: 1.3,
            },
            Check { name: "arw_deg_rth", read: arw, truth: ARW_DEG_RTH, accuracy: None, max_width: 3.0 },
        ],
    );
}
