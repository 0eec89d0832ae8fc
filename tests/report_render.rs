//! The certificate: content, verdicts against the spec limits, determinism,
//! and the convergence recorder's bounded history.

mod report_support;

use station::report::{render, Convergence, ConvergenceRecorder, RunMeta, SpecConfig};
use station::result::CalibrationResult;

use report_support::{paper_truth, synthetic_run};

fn count(h: &str, needle: &str) -> usize {
    h.matches(needle).count()
}

#[test]
fn report_holds_tables_and_one_plot_per_figure() {
    let r = synthetic_run(1);
    let mut meta = RunMeta::default();
    meta.push("Run", "42");
    let rep = render(&r, &SpecConfig::default(), &meta).unwrap();
    assert!(rep.passed, "the synthetic run is within the default limits");
    let h = &rep.html;
    assert!(h.starts_with("<!DOCTYPE html>"));
    // Figures 2-4 of the paper, the accelerometer bias, the residuals.
    let files: Vec<&str> = rep.figures.iter().map(|f| f.file.as_str()).collect();
    assert_eq!(
        files,
        ["gyro_bias.svg", "gyro_scale_factor.svg", "gyro_misalignment.svg", "accel_bias.svg", "velocity_residuals.svg"]
    );
    assert_eq!(count(h, "<svg"), 5, "inline SVG, one per figure");
    assert!(!h.contains("<?xml"), "no XML prolog inside HTML");
    assert!(!h.contains("src=\"http") && !h.contains("href=\"http") && !h.contains("<script"), "self-contained");
    // 15 parameters, each PASS.
    assert_eq!(count(h, "<tr class=\"pass\">"), 15);
    for sym in ["eps_x", "dk_y", "M_zy", "nabla_z", "0123abcd", "SN0001", "Operator", "42"] {
        assert!(h.contains(sym), "missing {sym}");
        assert!(rep.markdown.contains(sym), "markdown missing {sym}");
    }
    // Steps marked on the plots: 6 step lines in each of the 15 panels + residuals.
    assert!(rep.figures[0].svg.contains("<polygon"), "1-sigma band");
    // Markdown references the SVG files.
    for f in &files {
        assert!(rep.markdown.contains(&format!("]({f})")), "{f}");
    }
}

#[test]
fn report_is_deterministic() {
    let r = synthetic_run(2);
    let a = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    let b = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    assert_eq!(a.html, b.html);
    assert_eq!(a.markdown, b.markdown);
}

#[test]
fn verdicts_follow_the_spec_limits() {
    let r = synthetic_run(3);
    let mut spec = SpecConfig::default();
    spec.gyro_scale_factor_ppm.max_sigma = 0.1; // the run reached 0.2 ppm
    spec.gyro_misalignment_arcsec.max_abs = 100.0; // M_xz and M_zy are over 100 arcsec
    let rep = render(&r, &spec, &RunMeta::default()).unwrap();
    assert!(!rep.passed);
    assert_eq!(count(&rep.html, "<td>FAIL (sigma)</td>"), 3);
    assert_eq!(count(&rep.html, "<td>FAIL (value)</td>"), 2);
    assert!(rep.html.contains("class=\"verdict fail\""));

    // An unobservable state fails as such, and its missing number does not break the report.
    let mut r = paper_truth();
    r.gyro.as_mut().unwrap().bias_sigma_deg_h = [0.003; 3];
    r.gyro.as_mut().unwrap().scale_factor_ppm[0] = f64::NAN;
    r.run.insert("unobservable".into(), serde_json::json!(["dk_x"]));
    let rep = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    assert_eq!(count(&rep.html, "<td>FAIL (unobservable)</td>"), 1);
    assert!(rep.html.contains("no convergence history"));
}

#[test]
fn observability_table_from_the_engine_run_map() {
    let mut r = synthetic_run(4);
    r.run.insert(
        "observability".into(),
        serde_json::json!({
            "eps_x": {"unit": "deg/h", "prior_sigma": 1.0, "sigma": 0.003, "sigma_ratio": 0.003, "observable": true},
            "dk_x": {"unit": "ppm", "prior_sigma": 500.0, "sigma": 400.0, "sigma_ratio": 0.8, "observable": false},
        }),
    );
    r.run.insert(
        "steps".into(),
        serde_json::json!([
            {"step": 1, "t_start_s": 0.0, "t_end_s": 300.0, "lost_samples": 0, "degraded": false,
             "variance_reduction_pct": {"eps_x": 99.5, "dk_x": 1.25}},
            {"step": 2, "t_start_s": 300.0, "t_end_s": 600.0, "lost_samples": 7, "degraded": true,
             "variance_reduction_pct": {"eps_x": 10.0, "dk_x": 2.0}}
        ]),
    );
    let rep = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    let h = &rep.html;
    assert!(h.contains("Observability per step") && h.contains("Step 2 %"));
    assert!(h.contains("<td>99.5</td>") && (h.contains("<td>1.2</td>") || h.contains("<td>1.3</td>")));
    assert!(h.contains("<td>NO</td>"));
    assert!(h.contains("DEGRADED"));
}

#[test]
fn recorder_keeps_a_bounded_history_that_ends_at_the_last_estimate() {
    let truth = paper_truth();
    let mut rec = ConvergenceRecorder::default();
    // Three hours of estimates at 1 Hz.
    for s in 0..10_800 {
        let mut e = truth.clone();
        e.gyro.as_mut().unwrap().bias_sigma_deg_h = [1.0 / (1.0 + s as f64); 3];
        rec.observe_estimate(s as f64, &e);
    }
    for k in 0..6 {
        rec.observe_step(k as f64 * 1800.0, k);
    }
    let mut r: CalibrationResult = truth.clone();
    rec.write_into(&mut r);
    let back: CalibrationResult = serde_json::from_str(&r.to_json_pretty()).unwrap();
    let c = Convergence::from_result(&back).unwrap().unwrap();
    assert!(c.t_s.len() <= 601 && c.t_s.len() >= 300, "{}", c.t_s.len());
    assert_eq!(*c.t_s.last().unwrap(), 10_799.0);
    assert_eq!(c.t_s[0], 0.0);
    assert_eq!(c.parameters.len(), 15);
    let p = c.param("gyro.bias.y").unwrap();
    assert_eq!(p.sigma.len(), c.t_s.len());
    assert_eq!(*p.sigma.last().unwrap(), Some(1.0 / 10_800.0));
    assert_eq!(c.steps.len(), 6);
    assert!(c.t_s.windows(2).all(|w| w[1] > w[0]));
}

#[test]
fn readme_spec_section_is_the_default_and_partial_limits_name_the_key() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let start = readme.find("```toml\n[spec]").expect("README shows [spec]") + "```toml\n".len();
    let toml = &readme[start..start + readme[start..].find("```").unwrap()];
    let cfg = station::config::Config::from_toml_str(toml, std::path::Path::new("README.md")).unwrap();
    assert_eq!(cfg.spec, SpecConfig::default());
    let err = station::config::Config::from_toml_str(
        "[spec.gyro_bias_deg_h]\nmax_abs = -1.0\nmax_sigma = 0.003\n",
        std::path::Path::new("t.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("spec.gyro_bias_deg_h.max_abs"), "{err}");
}

#[test]
fn the_certificate_names_the_stage1_record_stage2_applied() {
    let mut r = synthetic_run(1);
    r.run.insert("stage1_applied".into(), serde_json::json!(false));
    let rep = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    assert!(rep.markdown.contains("| Stage-1 compensation applied | none |"), "{}", rep.markdown);
    r.run.insert(
        "stage1_applied".into(),
        serde_json::json!({"id": "3", "date": "2026-12-13", "path": "var/results/stage1/SN0001/3.json", "serial_number": "SN0001"}),
    );
    let rep = render(&r, &SpecConfig::default(), &RunMeta::default()).unwrap();
    let row = "| Stage-1 compensation applied | record 3 of 2026-12-13 (var/results/stage1/SN0001/3.json) |";
    assert!(rep.markdown.contains(row), "{}", rep.markdown);
    assert!(rep.html.contains("record 3 of 2026-12-13"));
}
