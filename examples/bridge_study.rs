//! What the gap bridge leaves: simulated samples of the default path, one
//! gap of `m` samples at a time at random places (still and turning), the
//! front-end's angle and velocity totals compared with the clean stream's.
//! Prints, per gap length, the rms error of the bridged angle (arcsec) and
//! velocity (mm/s), the rms of the sigma the bridge reported, and the rms
//! of error/sigma, for the default simulated dither, a harsher one, and a
//! CAN unit that strips the dither itself (500 Hz).
//!
//! `cargo run --release --example bridge_study [GAPS_PER_CASE]`

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use station::config::Config;
use station::engine::frontend::FrontEnd;
use station::simrun::simulate;

const HISTORY: usize = 5000;
const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;

fn main() {
    let gaps: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(200);
    let only = std::env::var("ONLY_CASE").ok();
    for (name, amp, hz) in [
        ("default dither", [150.0; 3], [380.0, 420.0, 460.0]),
        ("harsh dither", [380.0, 300.0, 340.0], [330.0, 445.0, 560.0]),
        ("CAN at 500 Hz, dither stripped in the unit", [0.0; 3], [380.0, 420.0, 460.0]),
    ] {
        if only.as_deref().is_some_and(|o| !name.starts_with(o)) {
            continue;
        }
        let mut cfg = Config::default();
        if amp == [0.0; 3] {
            cfg.imu.sample_rate_hz = 500.0;
            cfg.filter.nav_rate_hz = 100.0;
            cfg.interface.kind = station::config::InterfaceKind::Can;
        }
        cfg.sim.dither.amplitude_arcsec = amp;
        cfg.sim.dither.frequency_hz = hz;
        if std::env::var("NO_VIB").is_ok() {
            cfg.sim.absorber.vibration_rms_arcsec = 0.0;
        }
        if std::env::var("NO_DITHER").is_ok() {
            cfg.sim.dither.amplitude_arcsec = [0.0; 3];
        }
        let mut samples = Vec::new();
        simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        println!("{name}: amplitude {amp:?} arcsec at {hz:?} Hz, {gaps} gaps per length");
        println!("  gap  | angle rms err (arcsec) | reported sigma | rms(err/sigma) | velocity rms err (mm/s) | sigma | rms(err/sigma) | angle |err| > 3 sigma");
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let lengths: Vec<usize> = std::env::var("GAP_LENGTHS")
            .ok()
            .map(|v| v.split(',').filter_map(|s| s.parse().ok()).collect())
            .unwrap_or_else(|| vec![1, 2, 10, 30, 100, 200]);
        for m in lengths {
            let (mut e2, mut s2, mut z2, mut ve2, mut vs2, mut vz2, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0);
            let mut over_3 = 0;
            for _ in 0..gaps {
                let at = station_drivers::sim::draw::index_in(&mut rng, 200_000, samples.len() - 2000);
                // 2 s before the gap: the history the stationary bridge measures.
                let slice = &samples[at - HISTORY..at + 1000];
                let run = |skip: Option<usize>| {
                    let mut fe = FrontEnd::new(&cfg.engine(), None).unwrap();
                    let mut out = Vec::new();
                    for (i, s) in slice.iter().enumerate() {
                        if skip.is_some_and(|k| (k..k + m).contains(&i)) {
                            continue;
                        }
                        fe.push(s, &mut out);
                    }
                    fe.flush(&mut out);
                    let th: nalgebra::Vector3<f64> = out.iter().map(|i| i.dtheta_rad).sum();
                    let dv: nalgebra::Vector3<f64> = out.iter().map(|i| i.dv_m_s).sum();
                    let var: nalgebra::Vector3<f64> = out.iter().map(|i| i.lost_dtheta_var_rad2).sum();
                    let vvar: nalgebra::Vector3<f64> = out.iter().map(|i| i.lost_dv_var_m2_s2).sum();
                    (th, dv, var, vvar, fe.counters())
                };
                let clean = run(None);
                let lossy = run(Some(HISTORY));
                if lossy.4.bridged_samples != m as u64 {
                    continue;
                }
                for k in 0..3 {
                    let e = lossy.0[k] - clean.0[k];
                    e2 += e * e;
                    s2 += lossy.2[k];
                    z2 += e * e / lossy.2[k];
                    over_3 += usize::from(e * e > 9.0 * lossy.2[k]);
                    if std::env::var("VERBOSE").is_ok() && e * e > 9.0 * lossy.2[k] {
                        println!(
                            "    gap {m} at sample {at} axis {k}: error {:.2} arcsec, sigma {:.2}",
                            e / ARCSEC,
                            lossy.2[k].sqrt() / ARCSEC
                        );
                    }
                    let v = lossy.1[k] - clean.1[k];
                    ve2 += v * v;
                    vs2 += lossy.3[k];
                    vz2 += v * v / lossy.3[k];
                    n += 1;
                }
            }
            if n == 0 {
                println!("  {m:4} | not bridged: the navigation restarts");
                continue;
            }
            let nf = n as f64;
            println!(
                "  {m:4} | {:22.3} | {:14.3} | {:14.2} | {:23.4} | {:5.4} | {:14.2} | {over_3} of {n}",
                (e2 / nf).sqrt() / ARCSEC,
                (s2 / nf).sqrt() / ARCSEC,
                (z2 / nf).sqrt(),
                (ve2 / nf).sqrt() * 1e3,
                (vs2 / nf).sqrt() * 1e3,
                (vz2 / nf).sqrt()
            );
        }
    }
}
