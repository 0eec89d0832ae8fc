//! Covariance analysis of the default paths.

use station::config::Config;
use station::engine::predict_sigmas;

fn show(p: &station::engine::Prediction) {
    for o in &p.observability {
        eprintln!(
            "{:8} prior {:10.4} sigma {:10.5} {:6} {} steps: {:?}",
            o.state,
            o.prior_sigma,
            o.sigma,
            o.unit,
            if o.observable { "ok" } else { "UNOBSERVABLE" },
            o.reduction_pct.iter().map(|r| format!("{r:.0}")).collect::<Vec<_>>()
        );
    }
    eprintln!("duration {:.0} s, steps found {}", p.duration_s, p.steps_found);
}

#[test]
fn default_table_path_observes_every_state() {
    let cfg = Config::default();
    let p = predict_sigmas(&cfg).unwrap();
    show(&p);
    assert!(p.observability.iter().all(|o| o.observable));
    assert!(p.duration_s < 1800.0);
}
