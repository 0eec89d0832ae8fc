//! What each bridged gap of a whole capture left, against the simulator's
//! truth: the link-fault test's realistic unit, its capture damaged as the
//! test damages it (random drops, or CRC-corrupted frames through the
//! decoder), both streams through the front-end, and per gap the jump in
//! the angle difference (damaged minus clean, body axes) over the reported
//! sigma. Groups the gaps by what the unit was doing (still or turning, and
//! how soon after a segment start) to find where the bridge is not honest.
//!
//! `cargo run --release --example gap_errors -- [drop|crc] [SEEDS|S1,S2,..] [PLACES]`

use station::config::Config;
use station::engine::frontend::{FrontEnd, NavIncrement};
use station::simrun::simulate;
use station_drivers::imu::frame::{encode_sample, FrameDecoder};
use station_drivers::imu::Sample;
use station_drivers::sim::faults::FaultInjector;
use station_drivers::sim::SimFaultConfig;

// The link-fault test's unit (`realistic`), the same file.
#[path = "../tests/seeds_support/mod.rs"]
mod seeds_support;
use seeds_support::realistic;

const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;

fn front_end(cfg: &Config, samples: &[Sample]) -> Vec<NavIncrement> {
    let mut fe = FrontEnd::new(&cfg.engine(), None).unwrap();
    let mut out = Vec::new();
    for s in samples {
        fe.push(s, &mut out);
    }
    fe.flush(&mut out);
    out
}

/// The samples through the damaged link, as `tests/link_faults.rs` damages them.
fn damage(cfg: &Config, samples: &[Sample], kind: &str, seed: u64, places: u64) -> Vec<Sample> {
    let fs = cfg.imu.sample_rate_hz;
    let inj_seed = seed.wrapping_mul(7919) ^ places.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    if kind == "drop" {
        let mut inj =
            FaultInjector::new(&SimFaultConfig { drop_probability: 1e-4, ..Default::default() }, fs, inj_seed);
        samples.iter().filter(|_| !inj.drop_sample()).copied().collect()
    } else {
        let f = SimFaultConfig {
            corrupt_probability: 1e-4,
            garbage_bursts_per_min: 30.0,
            garbage_burst_bytes: 57,
            ..Default::default()
        };
        let mut inj = FaultInjector::new(&f, fs, inj_seed);
        let mut dec = FrameDecoder::new();
        let (mut v, mut bytes) = (Vec::new(), Vec::new());
        for s in samples {
            bytes.clear();
            inj.emit_frame(&encode_sample(s), &mut bytes);
            dec.push(&bytes, &mut |s| v.push(s));
        }
        dec.finish(&mut |s| v.push(s));
        v
    }
}

/// Which gap moves a parameter most: the gaps' sample indices, the
/// capture calibrated with only a subset of them lost, halving the subset
/// towards the larger move (moves add, nearly: each gap's is small).
fn bisect(cfg: &Config, samples: &[Sample], got: &[Sample], param: usize) {
    use station::engine::calibrate;
    // Lost sample indices: the received seq stream against the full one.
    let mut lost = Vec::new();
    let mut j = 0;
    for (i, s) in samples.iter().enumerate() {
        if j < got.len() && got[j].seq == s.seq && got[j].t_us == s.t_us {
            j += 1;
        } else {
            lost.push(i);
        }
    }
    let value = |gone: &[usize]| -> (f64, f64) {
        let set: std::collections::HashSet<usize> = gone.iter().copied().collect();
        let it = samples.iter().enumerate().filter(|(i, _)| !set.contains(i)).map(|(_, s)| *s);
        let r = calibrate(&cfg.engine(), None, 2, |_| Ok::<_, String>(it.clone()), &mut |_, _| {}).unwrap();
        let g = r.gyro.unwrap();
        let m = g.misalignment_arcsec.to_array();
        let ms = g.misalignment_sigma_arcsec.to_array();
        let all: Vec<(f64, f64)> = (0..3)
            .map(|k| (g.bias_deg_h[k], g.bias_sigma_deg_h[k]))
            .chain((0..3).map(|k| (g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k])))
            .chain((0..6).map(|k| (m[k], ms[k])))
            .collect();
        all[param]
    };
    let (clean, sigma_clean) = value(&[]);
    let (full, sigma) = value(&lost);
    println!(
        "parameter {param}: clean {clean:.5} (sigma {sigma_clean:.5}), {} samples lost: {full:.5} (sigma {sigma:.5}); \
         moved {:.2} lost sigma",
        lost.len(),
        (full - clean) / (sigma * sigma - sigma_clean * sigma_clean).sqrt()
    );
    let mut set = lost;
    let mut moved = full - clean;
    while set.len() > 1 {
        let (a, b) = set.split_at(set.len() / 2);
        let moved_a = value(a).0 - clean;
        let moved_b = moved - moved_a;
        println!(
            "  {} gaps from sample {}: moved {moved_a:.5}; {} from {}: {moved_b:.5}",
            a.len(),
            a[0],
            b.len(),
            b[0]
        );
        (set, moved) = if moved_a.abs() >= moved_b.abs() { (a.to_vec(), moved_a) } else { (b.to_vec(), moved_b) };
    }
    let at = set[0];
    println!("the gap at sample {at} (t {:.3} s) moves it {moved:.5}", at as f64 / cfg.imu.sample_rate_hz);
}

#[derive(Default)]
struct Group {
    n: usize,
    z2: f64,
    over3: usize,
    e2: f64,
    v: f64,
}

fn main() {
    let mut args = std::env::args().skip(1).peekable();
    // `bisect KIND SEED PLACES PARAM`: which gap moves parameter PARAM
    // (0-2 gyro bias, 3-5 scale factor, 6-11 misalignment) most.
    if args.peek().map(String::as_str) == Some("bisect") {
        let v: Vec<String> = args.skip(1).collect();
        let (kind, seed, places, param) =
            (v[0].clone(), v[1].parse().unwrap(), v[2].parse().unwrap(), v[3].parse().unwrap());
        let cfg = realistic(seed);
        let mut samples = Vec::new();
        simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        let got = damage(&cfg, &samples, &kind, seed, places);
        bisect(&cfg, &samples, &got, param);
        return;
    }
    let kind = args.next().unwrap_or_else(|| "crc".into());
    // A count (seeds 1..=N) or a list ("1,14,15").
    let seeds: Vec<u64> = match args.next() {
        Some(a) if a.contains(',') => a.split(',').filter_map(|s| s.parse().ok()).collect(),
        Some(a) => (1..=a.parse().unwrap_or(4)).collect(),
        None => (1..=4).collect(),
    };
    let places: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(0);
    let names = ["still", "turning", "first 20 s of a segment"];
    let mut groups: Vec<Group> = (0..3).map(|_| Group::default()).collect();
    // Gaps on an axis turning at 10-40 and over 40 deg/s: (n, sum of z
    // signed by the turn's direction, sum of z^2).
    let mut fast = [(0usize, 0.0f64, 0.0f64); 2];
    // (seed, axis, t, z) of the gaps on an axis turning over 40 deg/s.
    let mut fast_gaps: Vec<(u64, usize, f64, f64)> = Vec::new();
    for seed in seeds {
        let cfg = realistic(seed);
        let mut samples = Vec::new();
        simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        let got = damage(&cfg, &samples, &kind, seed, places);
        let clean = front_end(&cfg, &samples);
        let lossy = front_end(&cfg, &got);
        assert_eq!(clean.len(), lossy.len(), "seed {seed}: a gap restarted the navigation");
        // Cumulative angle difference, and the gaps' increments.
        let mut diff = vec![nalgebra::Vector3::zeros(); clean.len() + 1];
        for k in 0..clean.len() {
            diff[k + 1] = diff[k] + lossy[k].dtheta_rad - clean[k].dtheta_rad;
        }
        let marks: Vec<usize> = (0..lossy.len()).filter(|&k| lossy[k].lost_samples > 0).collect();
        let seg_start = clean[0].t_s;
        for (j, &k) in marks.iter().enumerate() {
            // The FIR spreads a gap's error over its span: take the
            // difference half a second before this gap and before the next.
            let before = k.saturating_sub(50);
            let after = marks.get(j + 1).map_or(clean.len(), |&n| n.saturating_sub(50));
            if after <= k + 50 || (j > 0 && before <= marks[j - 1]) {
                continue;
            }
            let e = diff[after] - diff[before];
            let rate = clean[k].dtheta_rad.norm() / clean[k].dt_s;
            let g = if clean[k].t_s - seg_start < 20.0 {
                2
            } else if rate > 0.1f64.to_radians() {
                1
            } else {
                0
            };
            for a in 0..3 {
                let var = lossy[k].lost_dtheta_var_rad2[a];
                let z = e[a] / var.sqrt();
                // Signed: the error along this axis's own turn.
                let rate_a = clean[k].dtheta_rad[a] / clean[k].dt_s;
                if rate_a.abs() > 40f64.to_radians() {
                    fast_gaps.push((seed, a, clean[k].t_s, z));
                }
                if rate_a.abs() > 10f64.to_radians() {
                    let b = &mut fast[usize::from(rate_a.abs() > 40f64.to_radians())];
                    b.0 += 1;
                    b.1 += z * rate_a.signum();
                    b.2 += z * z;
                }
                let gr = &mut groups[g];
                gr.n += 1;
                gr.z2 += z * z;
                gr.e2 += e[a] * e[a];
                gr.v += var;
                let window = std::env::var("GAP_WINDOW").ok().and_then(|w| {
                    let (a, b) = w.split_once(',')?;
                    Some((a.parse::<f64>().ok()?, b.parse::<f64>().ok()?))
                });
                let in_window = window.is_some_and(|(a, b)| (a..b).contains(&clean[k].t_s));
                if z.abs() > 3.0 {
                    gr.over3 += 1;
                }
                if z.abs() > 3.0 || in_window {
                    println!(
                        "seed {seed} t {:8.2} s rate {:7.3} deg/s axis {a} lost {} {}: error {:.3} arcsec, sigma {:.3}, z {z:.2}",
                        clean[k].t_s,
                        rate.to_degrees(),
                        lossy[k].lost_samples,
                        names[g],
                        e[a] / ARCSEC,
                        var.sqrt() / ARCSEC
                    );
                }
            }
        }
    }
    println!("{kind}, places {places}: per gap and axis");
    // Are two gaps in the same fast turn (same axis, within 20 s) correlated?
    let (mut pairs, mut zz) = (0usize, 0.0);
    for (i, a) in fast_gaps.iter().enumerate() {
        for b in &fast_gaps[i + 1..] {
            if a.0 == b.0 && a.1 == b.1 && (b.2 - a.2).abs() < 20.0 {
                pairs += 1;
                zz += a.3 * b.3;
            }
        }
    }
    let np = pairs.max(1) as f64;
    println!("  pairs of gaps in one fast turn: {pairs}, mean z_i z_j {:+.3} (+-{:.3})", zz / np, 1.0 / np.sqrt());
    for (name, (n, sz, sz2)) in ["turning 10-40 deg/s on the axis", "turning over 40 deg/s"].iter().zip(fast) {
        let nf = n.max(1) as f64;
        println!(
            "  {name:32} n {n:5}  mean z along the turn {:+.3} (+-{:.3})  rms(z) {:.3}",
            sz / nf,
            1.0 / nf.sqrt(),
            (sz2 / nf).sqrt()
        );
    }
    for (g, name) in groups.iter().zip(names) {
        let n = g.n.max(1) as f64;
        println!(
            "  {name:26} n {:5}  rms error {:.3} arcsec  rms sigma {:.3}  rms(z) {:.3}  |z|>3: {}",
            g.n,
            (g.e2 / n).sqrt() / ARCSEC,
            (g.v / n).sqrt() / ARCSEC,
            (g.z2 / n).sqrt(),
            g.over3
        );
    }
}
