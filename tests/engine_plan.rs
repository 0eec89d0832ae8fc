//! Covariance analysis of the default paths.

use station::config::Config;
use station::path::predict::predict_sigmas;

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

#[test]
fn a_path_of_vertical_turns_leaves_scale_factors_unobservable() {
    let mut cfg = Config::default();
    cfg.path.steps.truncate(1); // Z up, half turns about the vertical only
    let p = predict_sigmas(&cfg).unwrap();
    let verdict = |name: &str| p.observability.iter().find(|o| o.state == name).unwrap().observable;
    // Turns about the vertical show scale factors only as heading error.
    assert!(!verdict("dk_x") && !verdict("dk_y") && !verdict("dk_z"));
    // The horizontal biases and the vertical axis's misalignment are seen.
    assert!(verdict("eps_x") && verdict("eps_y") && verdict("M_xz") && verdict("M_yz"));
    // Unobservable values are not numbers in the result (JSON null).
    let g = p.result.gyro.as_ref().unwrap();
    assert!(g.scale_factor_ppm.iter().all(|v| v.is_nan()));
    assert!(p.result.to_json_pretty().contains("\"scale_factor_ppm\": [\n      null"));
    let listed = p.result.run["unobservable"].as_array().unwrap();
    assert!(listed.iter().any(|v| v == "dk_z"));
}
