//! Honest calibration on an imperfect link (issue "Honest calibration on a
//! real link"): the default path on the simulator with realistic noise and
//! the paper's Table 1 errors, ten seeds, each capture calibrated clean and
//! again after the link lost or corrupted frames:
//! random drops at 1e-5, 1e-4 and 1e-3 of frames; bursts of 2, 10 and 100
//! frames; CRC-corrupted frames with garbage between frames (through the
//! ICD 1 byte decoder); CAN at 500 Hz with incomplete samples (through the
//! ICD 2 assembler).
//!
//! In every case every error is within 3 sigma and the Monte Carlo
//! rms(error/sigma) of each parameter family is between 1/1.5 and 1.5.
//! At 1e-5 every sigma stays within 1.1x of the clean capture's (the
//! issue's bound; with the stationary bridge the largest growth there is
//! 1.01-1.09x per family, gyro scale factor 1.093; with the cubic bridge it
//! was 1.13-1.22x): each lost frame costs about 0.3 arcsec of attitude on
//! the simulated unit's absorber sway (`examples/bridge_study.rs`). The
//! table also prints, per family, the shift of each estimate from the clean
//! capture's over what the lost samples cost, (x - x_clean) /
//! sqrt(sigma^2 - sigma_clean^2): about 1 when the sigmas grow as much as
//! the estimates move. The table the test prints
//! (`-- --nocapture`) is the one in the note.
//!
//! "Every error within 3 sigma" over 150 errors per case is strict: even
//! normal, honest errors pass 3 sigma somewhere in 150 about one time in
//! three (fewer here, the families being correlated). With other fault
//! places for the same seeds (`LINK_FAULT_PLACES=1`, `=2`, 20 seeds,
//! CRC-corrupted frames) the per-gap errors stay honest
//! (`examples/gap_errors.rs`: rms(error/sigma) 0.96-1.04, no bias along a
//! turn, no correlation between gaps in one turn), and the estimates'
//! shifts have rms 0.81-1.13 lost sigmas, but place set 2 has errors of
//! 3.4 and 3.5 sigma: six gaps in one 50 deg/s turn whose errors sum to
//! -3.4 of their joint sigma, a chance of about 1 in 1500 per turn.

mod seeds_support;

use station::config::{Config, InterfaceKind};
use station::engine::calibrate;
use station::result::CalibrationResult;
use station::simrun::simulate;
use station_drivers::imu::can::{encode_can_sample, CanAssembler};
use station_drivers::imu::frame::{encode_sample, FrameDecoder};
use station_drivers::imu::Sample;
use station_drivers::sim::faults::FaultInjector;
use station_drivers::sim::SimFaultConfig;

use seeds_support::{over_seeds, realistic};

/// Ten seeds; `LINK_FAULT_SEEDS=N` runs more (a study, not the test).
fn seeds() -> u64 {
    std::env::var("LINK_FAULT_SEEDS").ok().and_then(|s| s.parse().ok()).unwrap_or(10)
}
/// Other fault places for the same seeds (`LINK_FAULT_PLACES=K`, a study:
/// K = 0 is the test's).
fn places() -> u64 {
    std::env::var("LINK_FAULT_PLACES").ok().and_then(|s| s.parse().ok()).unwrap_or(0)
}
const FAMILIES: [&str; 4] = ["gyro bias", "gyro scale factor", "gyro misalignment", "accel bias"];

/// Estimate, sigma and truth of the 15 parameters, with each one's family.
fn rows(est: &CalibrationResult, truth: &CalibrationResult) -> Vec<(usize, f64, f64, f64)> {
    let (g, a) = (est.gyro.as_ref().unwrap(), est.accel.as_ref().unwrap());
    let (tg, ta) = (truth.gyro.as_ref().unwrap(), truth.accel.as_ref().unwrap());
    let mut v = Vec::new();
    for k in 0..3 {
        v.push((0, g.bias_deg_h[k], g.bias_sigma_deg_h[k], tg.bias_deg_h[k]));
    }
    for k in 0..3 {
        v.push((1, g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k], tg.scale_factor_ppm[k]));
    }
    let (m, ms, tm) =
        (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array(), tg.misalignment_arcsec.to_array());
    for k in 0..6 {
        v.push((2, m[k], ms[k], tm[k]));
    }
    for k in 0..3 {
        v.push((3, a.bias_m_s2[k], a.bias_sigma_m_s2[k], ta.bias_m_s2[k]));
    }
    v
}

/// How the link damaged the stream.
#[derive(Debug, Clone, Copy)]
enum Fault {
    Clean,
    Drop(f64),
    Burst(u32),
    /// CRC-corrupted frames and garbage between frames, through the decoder.
    Bytes,
    /// CAN frames lost (each sample is three frames), through the assembler.
    CanFrames(f64),
}

impl Fault {
    fn label(&self) -> String {
        match self {
            Fault::Clean => "clean".into(),
            Fault::Drop(p) => format!("drop {p:e}"),
            Fault::Burst(n) => format!("burst {n}"),
            Fault::Bytes => "crc+garbage".into(),
            Fault::CanFrames(p) => format!("CAN frame loss {p:e}"),
        }
    }
}

/// The samples a reader would have got through the damaged link, and how
/// many were lost on the way.
fn damage(samples: &[Sample], fault: Fault, seed: u64, fs_hz: f64) -> (Vec<Sample>, u64) {
    let faults = |f: SimFaultConfig| {
        FaultInjector::new(&f, fs_hz, seed.wrapping_mul(7919) ^ places().wrapping_mul(0x9e37_79b9_7f4a_7c15))
    };
    let drop_with = |f: SimFaultConfig| {
        let mut inj = faults(f);
        let v: Vec<Sample> = samples.iter().filter(|_| !inj.drop_sample()).copied().collect();
        let lost = (samples.len() - v.len()) as u64;
        (v, lost)
    };
    match fault {
        Fault::Clean => (samples.to_vec(), 0),
        Fault::Drop(p) => drop_with(SimFaultConfig { drop_probability: p, ..Default::default() }),
        // Two bursts a minute: about 54 over the default path.
        Fault::Burst(n) => {
            drop_with(SimFaultConfig { drop_bursts_per_min: 2.0, drop_burst_samples: n, ..Default::default() })
        }
        Fault::Bytes => {
            let mut inj = faults(SimFaultConfig {
                corrupt_probability: 1e-4,
                garbage_bursts_per_min: 30.0,
                garbage_burst_bytes: 57,
                ..Default::default()
            });
            let mut dec = FrameDecoder::new();
            let (mut v, mut bytes) = (Vec::with_capacity(samples.len()), Vec::new());
            for s in samples {
                bytes.clear();
                inj.emit_frame(&encode_sample(s), &mut bytes);
                dec.push(&bytes, &mut |s| v.push(s));
            }
            dec.finish(&mut |s| v.push(s));
            let c = dec.counters();
            assert_eq!(c.crc_errors, inj.counts.corrupted_frames, "decoder counters");
            let lost = (samples.len() - v.len()) as u64;
            assert_eq!(c.lost_samples, lost, "decoder counters");
            (v, lost)
        }
        Fault::CanFrames(p) => {
            let mut inj = faults(SimFaultConfig { drop_probability: p, ..Default::default() });
            let mut asm = CanAssembler::new(0x180, fs_hz);
            let mut v = Vec::with_capacity(samples.len());
            for (k, s) in samples.iter().enumerate() {
                let frames = encode_can_sample(s, 0x180, k % 100 == 0).unwrap();
                let t_us = (k as f64 * 1e6 / fs_hz) as i64;
                for f in frames.rx(t_us) {
                    if !inj.drop_sample() {
                        asm.push(&f, &mut |s| v.push(s));
                    }
                }
            }
            asm.finish(&mut |s| v.push(s));
            let lost = (samples.len() - v.len()) as u64;
            assert_eq!(asm.counters().lost_samples, lost, "assembler counters");
            (v, lost)
        }
    }
}

/// A CAN unit: 500 Hz, the dither stripped inside the unit.
fn can_unit(seed: u64) -> Config {
    let mut cfg = realistic(seed);
    cfg.imu.sample_rate_hz = 500.0;
    cfg.filter.nav_rate_hz = 100.0;
    cfg.sim.dither.amplitude_arcsec = [0.0; 3];
    cfg.interface.kind = InterfaceKind::Can;
    cfg
}

/// Per case, per seed: (lost samples, rows).
type Outcome = Vec<(u64, u64, Vec<(usize, f64, f64, f64)>)>;

fn run(make: &(dyn Fn(u64) -> Config + Sync), cases: &[Fault]) -> Vec<Outcome> {
    assert!(matches!(cases[0], Fault::Clean), "the clean capture first: the others are judged against it");
    let per_seed = over_seeds(seeds(), |seed| {
        let cfg = make(seed);
        let mut samples = Vec::new();
        let sim = simulate(&cfg, &mut |s| samples.push(*s)).expect("simulate");
        let mut per_case = Vec::new();
        for f in cases {
            let (got, lost) = damage(&samples, *f, seed, cfg.imu.sample_rate_hz);
            let r = calibrate(&cfg.engine(), None, 2, |_| Ok::<_, String>(got.iter().copied()), &mut |_, _| {});
            let est = r.unwrap_or_else(|e| panic!("seed {seed}, {}: {e}", f.label()));
            check_link_record(&est, lost, short_runs(&got), seed, *f);
            per_case.push((seed, lost, rows(&est, &sim.truth)));
        }
        per_case
    });
    // Seed-major to case-major.
    (0..cases.len()).map(|i| per_seed.iter().map(|s| s[i].clone()).collect()).collect()
}

/// Received samples between two gaps closer than 12 samples (a `seq` jump
/// on each side): the engine gives them up with the gaps
/// (docs/lost-data.md).
fn short_runs(got: &[Sample]) -> u64 {
    let gap_after: Vec<usize> = (1..got.len()).filter(|&i| got[i].seq != got[i - 1].seq.wrapping_add(1)).collect();
    gap_after.windows(2).map(|w| (w[1] - w[0]) as u64).filter(|&run| run < 12).sum()
}

/// The result says what the link lost, and what was bridged. The engine's
/// count adds at most the few received samples it gives up between two
/// gaps closer than 12 samples.
fn check_link_record(est: &CalibrationResult, lost: u64, short_runs: u64, seed: u64, f: Fault) {
    let link = &est.run["link"];
    let engine_lost = link["lost_samples"].as_u64().unwrap();
    let bridged = link["bridged_samples"].as_u64().unwrap();
    assert!(
        engine_lost >= lost && engine_lost <= lost + short_runs,
        "seed {seed}, {}: {lost} lost on the link, {short_runs} received between gaps closer than 12, {link}",
        f.label()
    );
    assert!(bridged <= engine_lost && (lost == 0 || bridged > 0), "seed {seed}, {}: {link}", f.label());
    assert_eq!(lost > 0, link["injected_attitude_var_arcsec2"].as_f64().unwrap() > 0.0);
}

/// Print the table and return what is wrong (empty: all holds).
fn judge(cases: &[Fault], outcomes: &[Outcome]) -> Vec<String> {
    let mut bad = Vec::new();
    let clean = &outcomes[0];
    eprintln!(
        "{:22} {:>9}  {}",
        "case",
        "lost/run",
        FAMILIES.map(|f| format!("{f:>17}: max|z| rms(z) sigma/clean")).join("  ")
    );
    for (c, o) in cases.iter().zip(outcomes) {
        let lost = o.iter().map(|r| r.1).sum::<u64>() as f64 / o.len() as f64;
        let mut line = format!("{:22} {:>9.0} ", c.label(), lost);
        let mut shift_line = format!("{:22} shift/sqrt(lost var):", "");
        for (fam, fam_name) in FAMILIES.iter().enumerate() {
            let (mut max_z, mut sum_z2, mut n, mut growth) = (0.0f64, 0.0, 0, 0.0f64);
            for (run, clean_run) in o.iter().zip(clean) {
                for (row, clean_row) in run.2.iter().zip(&clean_run.2) {
                    if row.0 != fam {
                        continue;
                    }
                    let z = (row.1 - row.3) / row.2;
                    max_z = max_z.max(z.abs());
                    sum_z2 += z * z;
                    n += 1;
                    growth = growth.max(row.2 / clean_row.2);
                    if z.is_nan() || z.abs() > 3.0 {
                        let z_clean = (clean_row.1 - clean_row.3) / clean_row.2;
                        let lost_sigma = (row.2 * row.2 - clean_row.2 * clean_row.2).max(0.0).sqrt();
                        bad.push(format!(
                            "{}, seed {}: a {fam_name} error is {z:.2} sigma (clean capture {z_clean:.2}; \
                             moved by {:.2} of the {:.2} sigma the losses cost)",
                            c.label(),
                            run.0,
                            (row.1 - clean_row.1) / row.2,
                            lost_sigma / row.2
                        ));
                    }
                }
            }
            let rms = (sum_z2 / n as f64).sqrt();
            // The shift from the clean estimate over what the lost samples
            // cost: (x - x_clean) / sqrt(sigma^2 - sigma_clean^2). With an
            // honest bridge it is about N(0, 1), apart from the clean error.
            let (mut sum_h2, mut n_h) = (0.0, 0);
            for (run, clean_run) in o.iter().zip(clean) {
                for (row, clean_row) in run.2.iter().zip(&clean_run.2) {
                    let lost_var = row.2 * row.2 - clean_row.2 * clean_row.2;
                    if row.0 == fam && lost_var > 1e-6 * clean_row.2 * clean_row.2 {
                        sum_h2 += (row.1 - clean_row.1).powi(2) / lost_var;
                        n_h += 1;
                    }
                }
            }
            if n_h > 0 {
                shift_line += &format!("  {fam_name}: rms {:.2} (n {n_h})", (sum_h2 / n_h as f64).sqrt());
            }
            if !(1.0 / 1.5..=1.5).contains(&rms) {
                bad.push(format!("{}: Monte Carlo rms(error/sigma) of {fam_name} is {rms:.3}", c.label()));
            }
            // The bound on what a rare loss may cost: at 1e-5 of
            // frames lost, every sigma within 1.1x of the clean capture's.
            if matches!(c, Fault::Drop(p) if *p <= 1e-5) && growth > 1.1 {
                bad.push(format!("{}: a {fam_name} sigma grew {growth:.3}x (at most 1.1x)", c.label()));
            }
            line += &format!("  {:>17}  {max_z:6.2} {rms:6.3} {growth:9.3}", "");
        }
        eprintln!("{line}");
        eprintln!("{shift_line}");
    }
    bad
}

#[test]
fn serial_link_faults_cost_information_never_correctness() {
    let cases = [
        Fault::Clean,
        Fault::Drop(1e-5),
        Fault::Drop(1e-4),
        Fault::Drop(1e-3),
        Fault::Burst(2),
        Fault::Burst(10),
        Fault::Burst(100),
        Fault::Bytes,
    ];
    let cases = selected(&cases);
    let outcomes = run(&realistic, &cases);
    let bad = judge(&cases, &outcomes);
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The clean capture and the cases whose label contains
/// `LINK_FAULT_ONLY` (a study; unset: all of them).
fn selected(cases: &[Fault]) -> Vec<Fault> {
    let only = std::env::var("LINK_FAULT_ONLY").ok();
    let keep = |f: &Fault| matches!(f, Fault::Clean) || only.as_deref().is_none_or(|o| f.label().contains(o));
    cases.iter().copied().filter(keep).collect()
}

#[test]
fn can_incomplete_samples_cost_information_never_correctness() {
    let cases = [Fault::Clean, Fault::CanFrames(1e-4)];
    let outcomes = run(&can_unit, &cases);
    let bad = judge(&cases, &outcomes);
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
