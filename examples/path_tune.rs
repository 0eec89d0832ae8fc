//! Path tuning with the covariance analysis (`station path check` on
//! variants built in code): `cargo run --release --example path_tune -- VARIANT`.
use station::config::Config;
use station::engine::predict_sigmas;
use station::path::*;

fn turn(axis: TurnAxis, deg: f64, rate_deg_s: f64, dwell_s: f64) -> Turn {
    Turn { axis, deg, rate_deg_s, dwell_s }
}
fn half(axis: TurnAxis, n: usize, rate: f64, dwell: f64) -> Vec<Turn> {
    let mut v: Vec<Turn> = (0..n).map(|_| turn(axis, 180.0, rate, dwell)).collect();
    v.extend((0..n).map(|_| turn(axis, -180.0, rate, dwell)));
    v
}
fn horiz(n: usize, revs: f64, dwell: f64) -> Vec<Turn> {
    let mut v = half(TurnAxis::Inner, n, 30.0, dwell);
    if revs > 0.0 {
        v.push(turn(TurnAxis::Inner, revs, 50.0, dwell));
        v.push(turn(TurnAxis::Inner, -revs, 50.0, dwell));
    }
    v
}
fn st(name: &str, inner: f64, up: Option<(BodyAxis, BodyAxis)>, settle: f64, turns: Vec<Turn>) -> Step {
    Step {
        name: name.into(),
        inner_deg: Some(inner),
        outer_deg: Some(0.0),
        up: up.map(|u| u.0),
        inner_axis: up.map(|u| u.1),
        settle_s: settle,
        turns,
    }
}

fn main() {
    use BodyAxis::*;
    use TurnAxis::*;
    let args: Vec<String> = std::env::args().collect();
    let v = args.get(1).map(String::as_str).unwrap_or("a");
    let d: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(15.0);
    let revs: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3780.0);
    let n: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(2);
    let steps = match v {
        // the current default
        "a" => vec![
            st("1", 0.0, None, d, half(Outer, n, 30.0, d)),
            st("2", 90.0, None, d, half(Outer, n, 30.0, d)),
            st("3", 0.0, None, d, horiz(n, revs, d)),
            st("4", 0.0, Some((PlusX, PlusY)), d, half(Outer, n, 30.0, d)),
            st("5", 0.0, None, d, horiz(n, revs, d)),
            st("6", 0.0, Some((PlusY, PlusZ)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
        ],
        // four mounts: the diagonal one for alignment/vertical turns, then x, y, z each on the inner axis
        "b" => vec![
            st("1", 0.0, None, d, half(Outer, n, 30.0, d)),
            st("2", 90.0, None, d, half(Outer, n, 30.0, d)),
            st("3", 0.0, Some((PlusX, PlusY)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
            st("4", 0.0, Some((PlusY, PlusZ)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
            st("5", 0.0, Some((PlusZ, PlusX)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
        ],
        // three mounts, inner axes diag, y, x
        "c" => vec![
            st("1", 0.0, None, d, half(Outer, n, 30.0, d)),
            st("2", 90.0, None, d, half(Outer, n, 30.0, d)),
            st("3", 0.0, None, d, horiz(n, revs, d)),
            st("4", 0.0, Some((PlusX, PlusY)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
            st("5", 0.0, Some((PlusY, PlusX)), d, [half(Outer, n, 30.0, d), horiz(n, revs, d)].concat()),
        ],
        _ => panic!("variant"),
    };
    let path = PathConfig { name: v.into(), align_s: 60.0, steps };
    let env = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<f64>().ok());
    let mut cases = vec![("realistic", 0.002, 10.0), ("low", 0.0003, 5.0)];
    if let (Some(a), Some(v)) = (env("ARW"), env("VRW")) {
        cases = vec![("custom", a, v)];
    }
    for (label, arw, vrw) in cases {
        let mut cfg = Config::default();
        if let Some(z) = env("ZUPT") {
            cfg.filter.zupt_sigma_m_s = z;
        }
        cfg.path = path.clone();
        cfg.imu.arw_deg_rth = arw;
        cfg.imu.vrw_ug_rthz = vrw;
        let p = match predict_sigmas(&cfg) {
            Ok(p) => p,
            Err(e) => {
                println!("{v}: {e}");
                return;
            }
        };
        let g = p.result.gyro.as_ref().unwrap();
        let m = g.misalignment_sigma_arcsec.to_array();
        let mx = |a: &[f64]| a.iter().cloned().fold(0.0f64, f64::max);
        if std::env::var("BRIEF").is_ok() {
            println!(
                "{v} d={d} revs={revs} n={n} {label:9} T={:5.0}s bias {:.4} sf {:.3} mis {:.3}",
                p.duration_s,
                mx(&g.bias_sigma_deg_h),
                mx(&g.scale_factor_sigma_ppm),
                mx(&m)
            );
            continue;
        }
        println!(
            "{v} d={d} revs={revs} n={n} {label:9} T={:5.0}s bias {:.4} {:.4} {:.4} sf {:.3} {:.3} {:.3} mis {:.3} {:.3} {:.3} {:.3} {:.3} {:.3}",
            p.duration_s,
            g.bias_sigma_deg_h[0], g.bias_sigma_deg_h[1], g.bias_sigma_deg_h[2],
            g.scale_factor_sigma_ppm[0], g.scale_factor_sigma_ppm[1], g.scale_factor_sigma_ppm[2],
            m[0], m[1], m[2], m[3], m[4], m[5]
        );
    }
}
