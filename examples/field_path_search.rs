//! Searching operator paths for the extended model's gyro misalignments
//! (issue 13 (a)): the covariance prediction (`station path check`) of a
//! path with `filter.model = "extended"` against the same path with
//! `paper21` and perfect accelerometers, at realistic noise (ARW 0.002
//! deg/sqrt(h), VRW 10 ug/sqrt(Hz)).
//!
//! `cargo run --release --example field_path_search -- [--sim N] [--marks] [VARIANT...]`
//!
//! A variant is a name (`preset`, `flips` = `operator-18-face`,
//! `opposite`, ...) or a spec `FACES@SETTLE_S@DWELL_S[@ALIGN_S]`, faces
//! in order with their vertical turns, e.g.
//! `"Z:180 -Z:180 X:180 -X Y -Y:180 Z -Z X -X Y -Y@25@40"`; `FACE/MARK`
//! puts body axis MARK at the base's mark (`Y/X`), `--marks` gives every
//! other face the prediction's rule (x -> y -> z -> x).
//!
//! For each variant: duration, gyro `M_yx M_zx M_zy` 1-sigma (extended,
//! perfect accelerometers, ratio), the other gyro misalignments, the gyro
//! scale factors, the delay and the accelerometer misalignments; then the
//! 1-sigma of the sum and the difference of each gyro/accelerometer
//! misalignment pair (`M_yx + Ma_yx`, `M_yx - Ma_yx`, ...), which shows
//! which combination the path leaves weak.

use station::config::{Config, TableKind};
use station::engine::FilterModel;
use station::path::predict::predict_sigmas;
use station::path::{BodyAxis, PathConfig, Step, Turn, TurnAxis};

const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;

fn cfg(path: &PathConfig, model: FilterModel) -> Config {
    let mut c = Config::default();
    c.table.kind = TableKind::None;
    c.path = path.clone();
    c.imu.arw_deg_rth = 0.002;
    c.imu.vrw_ug_rthz = 10.0;
    c.filter.model = model;
    c
}

fn vturn(deg: f64, dwell_s: f64) -> Turn {
    Turn { axis: TurnAxis::Vertical, deg, rate_deg_s: 30.0, dwell_s }
}

/// `--marks`: each face put down with the next body axis at the base's
/// mark (as `operator-18-face` does), else at the simulated operator's
/// random heading.
static MARKS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn step(up: BodyAxis, settle_s: f64, turns: Vec<Turn>) -> Step {
    use BodyAxis::*;
    let mark = MARKS.load(std::sync::atomic::Ordering::Relaxed).then_some(match up {
        PlusZ | MinusZ => PlusX,
        PlusX | MinusX => PlusY,
        PlusY | MinusY => PlusZ,
    });
    Step {
        name: up.name().into(),
        inner_deg: None,
        outer_deg: None,
        up: Some(up),
        inner_axis: None,
        mark_axis: mark,
        settle_s,
        turns,
    }
}

fn parse_face(s: &str) -> BodyAxis {
    match s {
        "Z" => BodyAxis::PlusZ,
        "-Z" => BodyAxis::MinusZ,
        "X" => BodyAxis::PlusX,
        "-X" => BodyAxis::MinusX,
        "Y" => BodyAxis::PlusY,
        "-Y" => BodyAxis::MinusY,
        _ => panic!("face {s}"),
    }
}

/// A path from a spec: faces in order, `FACE[:T1,T2,...]` with vertical
/// turns (signed deg, 30 deg/s) after each, e.g. `Z:180,-180 -Z X -X`;
/// `settle_s` still on each face before its turns, `dwell_s` after each turn.
fn spec_path(spec: &str, settle_s: f64, dwell_s: f64, align_s: f64) -> PathConfig {
    PathConfig {
        name: spec.into(),
        align_s,
        steps: spec
            .split_whitespace()
            .map(|tok| {
                let (face, turns) = tok.split_once(':').unwrap_or((tok, ""));
                let turns = turns.split(',').filter(|t| !t.is_empty()).map(|t| vturn(t.parse().unwrap(), dwell_s));
                // `FACE/MARK`: this body axis at the base's mark.
                let (face, mark) = face.split_once('/').map_or((face, None), |(f, m)| (f, Some(parse_face(m))));
                let mut s = step(parse_face(face), settle_s, turns.collect());
                if mark.is_some() {
                    s.mark_axis = mark;
                }
                s
            })
            .collect(),
    }
}

/// Named variants, or `SPEC@SETTLE@DWELL` from the command line.
fn variants(args: &[String]) -> Vec<(String, PathConfig)> {
    let named = [
        ("opposite", "Z:180,-180 -Z:180,-180 X:180,-180 -X:180,-180 Y:180,-180 -Y:180,-180", 40.0, 40.0),
        ("opp no-turns", "Z -Z X -X Y -Y", 40.0, 40.0),
        ("opp12 no-turns", "Z -Z X -X Y -Y Z -Z X -X Y -Y", 40.0, 40.0),
        ("mixed12 no-turns", "Z -Z X -X Y -Y Z X Y -Z -X -Y", 40.0, 40.0),
        ("pairs18 no-turns", "Z -Z X -X Y -Y Z X -Z -X Z Y -Z -Y X Y -X -Y", 40.0, 40.0),
    ];
    let mut v: Vec<(String, PathConfig)> = Vec::new();
    if args.is_empty() || args.iter().any(|a| a == "preset") {
        v.push(("preset".into(), station::path::PathPreset::Field.path()));
    }
    if args.is_empty() || args.iter().any(|a| a == "flips") {
        v.push(("operator-18-face".into(), station::path::PathPreset::FieldFlips.path()));
    }
    for (name, spec, settle, dwell) in named {
        if args.is_empty() || args.iter().any(|a| a == name) {
            v.push((name.into(), spec_path(spec, settle, dwell, 120.0)));
        }
    }
    for a in args.iter().filter(|a| a.contains('@')) {
        let parts: Vec<&str> = a.split('@').collect();
        let num = |i: usize, d: f64| parts.get(i).and_then(|p| p.parse().ok()).unwrap_or(d);
        v.push((a.clone(), spec_path(parts[0], num(1, 40.0), num(2, 40.0), num(3, 120.0))));
    }
    v
}

/// The simulated check: `--sim N` runs each variant on seeds 1..=N in the
/// simulator (the realistic noise, dither and absorbers; the
/// simulated operator's own headings, rates and tilts), the extended model
/// on a unit with `SimAccelConfig::realistic()` accelerometers and
/// `paper21` on one without accelerometer errors, and prints per gyro
/// parameter the median and worst over seeds of the 1-sigma ratio.
fn simulated(path: &PathConfig, seeds: u64) {
    use station::engine::calibrate;
    use station::simrun::simulate;
    use station_drivers::sim::SimAccelConfig;
    let run = |seed: u64, model: FilterModel| -> Vec<f64> {
        let mut c = cfg(path, model);
        c.sim.seed = seed;
        c.sim.gyro.arw_deg_rth = 0.002;
        c.sim.dither.amplitude_arcsec = [150.0; 3];
        c.sim.dither.frequency_hz = [380.0, 420.0, 460.0];
        c.sim.absorber.deflection_arcsec_per_g = 60.0;
        c.sim.absorber.vibration_rms_arcsec = 2.0;
        c.sim.accel =
            if model == FilterModel::Extended { SimAccelConfig::realistic() } else { SimAccelConfig::default() };
        c.sim.accel.vrw_ug_rthz = 10.0;
        let mut samples = Vec::new();
        simulate(&c, &mut |s| samples.push(*s)).expect("simulate");
        let est = calibrate(&c.engine(), None, 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {})
            .expect("calibrate");
        let g = est.gyro.unwrap();
        let mut v = g.bias_sigma_deg_h.to_vec();
        v.extend(g.scale_factor_sigma_ppm);
        v.extend(g.misalignment_sigma_arcsec.to_array());
        v
    };
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); 12];
    let (mut ext, mut reference): (Vec<Vec<f64>>, Vec<Vec<f64>>) = (vec![Vec::new(); 12], vec![Vec::new(); 12]);
    for seed in 1..=seeds {
        let (e, r) = std::thread::scope(|sc| {
            let e = sc.spawn(|| run(seed, FilterModel::Extended));
            let r = sc.spawn(|| run(seed, FilterModel::Paper21));
            (e.join().unwrap(), r.join().unwrap())
        });
        for k in 0..12 {
            ratios[k].push(e[k] / r[k]);
            ext[k].push(e[k]);
            reference[k].push(r[k]);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let sig: Vec<String> =
        (0..12).map(|k| format!("{:.3}/{:.3}", median(&mut ext[k]), median(&mut reference[k]))).collect();
    println!("   simulated median 1-sigma extended/paper21 (bias deg/h, dk ppm, M arcsec): {}", sig.join(" "));
    let names = ["eps_x", "eps_y", "eps_z", "dk_x", "dk_y", "dk_z", "M_xy", "M_xz", "M_yx", "M_yz", "M_zx", "M_zy"];
    let cells: Vec<String> = ratios
        .iter_mut()
        .zip(names)
        .map(|(v, n)| {
            v.sort_by(f64::total_cmp);
            format!("{n} {:.2}/{:.2}", v[v.len() / 2], v[v.len() - 1])
        })
        .collect();
    println!("   simulated, {seeds} seeds, ratio median/worst: {}", cells.join(" "));
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let sim_seeds: Option<u64> = args.iter().position(|a| a == "--sim").map(|i| {
        let n = args.get(i + 1).and_then(|s| s.parse().ok()).unwrap_or(3);
        args.drain(i..(i + 2).min(args.len()));
        n
    });
    if let Some(i) = args.iter().position(|a| a == "--marks") {
        args.remove(i);
        MARKS.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    let f = |v: &[f64], d: usize| v.iter().map(|x| format!("{x:.d$}")).collect::<Vec<_>>().join(" ");
    for (name, path) in variants(&args) {
        let ext = match predict_sigmas(&cfg(&path, FilterModel::Extended)) {
            Ok(p) => p,
            Err(e) => {
                println!("{name}: {e}");
                continue;
            }
        };
        let refp = predict_sigmas(&cfg(&path, FilterModel::Paper21)).expect("paper21");
        let (ge, gr) = (ext.result.gyro.as_ref().unwrap(), refp.result.gyro.as_ref().unwrap());
        let me = ge.misalignment_sigma_arcsec.to_array(); // xy xz yx yz zx zy
        let mr = gr.misalignment_sigma_arcsec.to_array();
        let ratio: Vec<f64> = (0..6).map(|k| me[k] / mr[k]).collect();
        let dk_ratio: Vec<f64> = (0..3).map(|k| ge.scale_factor_sigma_ppm[k] / gr.scale_factor_sigma_ppm[k]).collect();
        let eps_ratio: Vec<f64> = (0..3).map(|k| ge.bias_sigma_deg_h[k] / gr.bias_sigma_deg_h[k]).collect();
        let worst = ratio.iter().chain(&dk_ratio).chain(&eps_ratio).fold(0.0f64, |m, r| m.max(*r));
        let worst_mis = me.iter().fold(0.0f64, |m, r| m.max(*r));
        let p = &ext.covariance;
        let sd = |i: usize| p[(i, i)].sqrt();
        // (gyro M index, accel Ma index): yx, zx, zy.
        let pairs = [(17usize, 24usize), (19, 25), (20, 26)];
        let comb: Vec<String> = pairs
            .iter()
            .map(|&(g, a)| {
                let sum = (p[(g, g)] + p[(a, a)] + 2.0 * p[(g, a)]).sqrt() / ARCSEC;
                let diff = (p[(g, g)] + p[(a, a)] - 2.0 * p[(g, a)]).sqrt() / ARCSEC;
                let rho = p[(g, a)] / (sd(g) * sd(a));
                format!("{sum:.2}/{diff:.2} rho {rho:+.3}")
            })
            .collect();
        println!(
            "worst ratio {worst:.2} worst M {worst_mis:.2} arcsec, {:.0} s: {name}\n   M yx zx zy {} (ref {}) x{} | M xy xz yz x{} {} | dk {} (ref {}) | tau {:.1} us | Ma {} | sum/diff {}",
            ext.duration_s,
            f(&[me[2], me[4], me[5]], 2),
            f(&[mr[2], mr[4], mr[5]], 2),
            f(&[ratio[2], ratio[4], ratio[5]], 2),
            f(&[ratio[0], ratio[1], ratio[3]], 2),
            f(&[me[0], me[1], me[3]], 2),
            f(&ge.scale_factor_sigma_ppm, 2),
            f(&gr.scale_factor_sigma_ppm, 2),
            sd(33) * 1e6,
            f(&[sd(24) / ARCSEC, sd(25) / ARCSEC, sd(26) / ARCSEC], 2),
            comb.join(", "),
        );
        println!(
            "   dk ratio {} bias {} deg/h (ref {}) ratio {}",
            f(&dk_ratio, 2),
            f(&ge.bias_sigma_deg_h, 4),
            f(&gr.bias_sigma_deg_h, 4),
            f(&eps_ratio, 2)
        );
        if let Some(n) = sim_seeds {
            simulated(&path, n);
        }
    }
}
