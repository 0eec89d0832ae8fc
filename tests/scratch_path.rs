use station::config::Config;
use station::engine::predict_sigmas;
use station::path::*;

fn t(axis: TurnAxis, deg: f64, rate: f64, dwell: f64) -> Turn { Turn { axis, deg, rate_deg_s: rate, dwell_s: dwell } }
fn st(name: &str, inner: f64, outer: f64, up: Option<BodyAxis>, settle: f64, turns: Vec<Turn>) -> Step {
    Step { name: name.into(), inner_deg: Some(inner), outer_deg: Some(outer), up, settle_s: settle, turns }
}

fn run(name: &str, p: PathConfig) {
    let mut cfg = Config::default();
    cfg.path = p;
    let pr = predict_sigmas(&cfg).unwrap();
    let s: Vec<String> = pr.observability.iter().map(|o| format!("{}={:.4}", o.state, o.sigma)).collect();
    eprintln!("{name}: {:.0}s steps {} | {}", pr.duration_s, pr.steps_found, s.join(" "));
    let p = pr.covariance;
    let i = 12;
    let row: Vec<String> = (0..21).map(|j| format!("{}:{:.2}", station::engine::filter::model::STATE_NAMES[j], p[(i, j)] / (p[(i, i)] * p[(j, j)]).sqrt())).collect();
    eprintln!("{}", row.join(" "));
}

fn env(k: &str, d: f64) -> f64 { std::env::var(k).ok().and_then(|s| s.parse().ok()).unwrap_or(d) }

#[test]
fn scratch() {
    use TurnAxis::{Inner, Outer};
    use BodyAxis::*;
    let r = env("R", 20.0);
    let d = env("D", 20.0);
    let n = env("N", 2.0) as usize;
    let big = env("BIG", 0.0);
    let halves = |axis: TurnAxis| {
        let mut v = Vec::new();
        for _ in 0..n { v.push(t(axis, 180.0, r, d)); }
        for _ in 0..n { v.push(t(axis, -180.0, r, d)); }
        if big > 0.0 && axis == Inner { v.push(t(axis, big, 50.0, d)); v.push(t(axis, -big, 50.0, d)); }
        v
    };
    let p = PathConfig {
        name: "x".into(),
        align_s: 60.0,
        steps: vec![
            st("1", 0.0, 0.0, None, d, halves(Outer)),
            st("2", 90.0, 0.0, None, d, halves(Outer)),
            st("3", 0.0, 0.0, None, d, halves(Inner)),
            st("4", 0.0, 0.0, Some(PlusX), d, halves(Outer)),
            st("5", 0.0, 0.0, None, d, halves(Inner)),
            st("6", 0.0, 0.0, Some(PlusY), d, halves(Outer)),
            st("7", 0.0, 0.0, None, d, halves(Inner)),
        ],
    };
    run(&format!("r{r} d{d} n{n} big{big}"), p);
}
