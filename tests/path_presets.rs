//! The path presets by the names of what they are (issue "A newcomer's
//! first hour"): the paper's six-step path as `paper` on the simulated
//! two-axis table, with its re-mounts, recovering the paper's Table 1
//! unit; the old names as aliases; the per-preset default filter model.

mod seeds_support;

use std::path::Path;

use station::config::Config;
use station::engine::{calibrate, FilterModel};
use station::path::predict::predict_sigmas;
use station::path::{compile, Op, PathPreset};
use station::simrun::simulate;

fn config(text: &str) -> Config {
    Config::from_toml_str(text, Path::new("test.toml")).unwrap()
}

#[test]
fn the_paper_preset_is_six_steps_with_four_remounts_and_observes_every_state() {
    let cfg = config("[path]\npreset = \"paper\"\n");
    assert_eq!(cfg.path, PathPreset::Paper.path());
    assert_eq!(cfg.path.steps.len(), 6);
    let ops = compile(&cfg.path, &cfg.table);
    // The re-mounts are operator prompts on the table: X up, Y up, then Z up and X up for steps 5 and 6.
    let remounts: Vec<_> = ops
        .iter()
        .filter_map(|op| match op {
            Op::Reorient { up, inner_axis, .. } => Some((up.name(), inner_axis.map(|a| a.name()))),
            _ => None,
        })
        .collect();
    assert_eq!(remounts, [("+X", Some("+Y")), ("+Y", Some("+Z")), ("+Z", Some("+X")), ("+X", Some("+Y"))]);
    let p = predict_sigmas(&cfg).unwrap();
    let blind: Vec<_> = p.observability.iter().filter(|o| !o.observable).map(|o| o.state).collect();
    assert!(blind.is_empty(), "the paper's path leaves {blind:?} unobservable");
    assert!(p.duration_s < 20.0 * 60.0, "{} s", p.duration_s);
    assert_eq!(cfg.filter.model, FilterModel::Paper21);
}

#[test]
fn the_paper_path_on_the_simulated_table_recovers_the_papers_unit_within_3_sigma() {
    // The simulator's defaults are the paper's Table 1 unit; realistic noise.
    seeds_support::over_seeds(3, |seed| {
        let mut cfg = seeds_support::realistic(seed);
        cfg.path = PathPreset::Paper.path();
        let mut samples = Vec::new();
        let run = simulate(&cfg, &mut |s| samples.push(*s)).unwrap();
        let est =
            calibrate(&cfg.engine(), None, 2, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {}).unwrap();
        let truth = station::report::params::parameters(&run.truth);
        let mut n = 0;
        for p in station::report::params::parameters(&est) {
            let Some(t) = truth.iter().find(|t| t.id() == p.id()) else { continue };
            let z = (p.value - t.value) / p.sigma;
            assert!(z.abs() <= 3.0, "seed {seed}: {} = {} (truth {}), {z:.2} sigma", p.id(), p.value, t.value);
            n += 1;
        }
        assert_eq!(n, 15, "seed {seed}: every parameter compared");
    });
}

#[test]
fn old_preset_names_give_the_same_paths_and_the_field_preset_defaults_to_the_extended_model() {
    for p in [PathPreset::Lab, PathPreset::Long, PathPreset::Field] {
        let table = if p == PathPreset::Field { "[table]\nkind = \"none\"\n" } else { "" };
        let new = config(&format!("{table}[path]\npreset = \"{}\"\n", p.name()));
        let old = config(&format!("{table}[path]\npreset = \"{}\"\n", p.deprecated_name().unwrap()));
        assert_eq!(new, old, "{}", p.name());
        assert_eq!(new.path, p.path());
    }
    // The default config is the default preset, with the same digest either way.
    assert_eq!(config("").digest(), config("[path]\npreset = \"table-5-step\"\n").digest());
    assert_eq!(config("").filter.model, FilterModel::Paper21);
    let field = config("[table]\nkind = \"none\"\n[path]\npreset = \"operator-6-face\"\n");
    assert_eq!(field.filter.model, FilterModel::Extended);
    // An explicit model wins.
    let explicit = config("[table]\nkind = \"none\"\n[path]\npreset = \"field\"\n[filter]\nmodel = \"paper21\"\n");
    assert_eq!(explicit.filter.model, FilterModel::Paper21);
    let (m, why) = station::path::filter_model_choice(Some("[path]\npreset = \"operator-6-face\"\n"));
    assert_eq!((m, why.contains("operator-6-face")), (Some(FilterModel::Extended), true), "{why}");
    let e = Config::from_toml_str("[path]\npreset = \"fast\"\n", Path::new("t.toml")).unwrap_err().to_string();
    assert!(e.contains("table-5-step") && e.contains("paper"), "{e}");
}

/// Every gyro 1-sigma of `path` with the extended model over the same
/// with `paper21` (perfect accelerometers), predicted (`station path check`).
fn worst_gyro_sigma_ratio(preset: &str) -> (f64, Config) {
    let ext = config(&format!("[table]\nkind = \"none\"\n[path]\npreset = \"{preset}\"\n"));
    assert_eq!(ext.filter.model, FilterModel::Extended, "{preset}: the field presets default to extended");
    let mut perfect = ext.clone();
    perfect.filter.model = FilterModel::Paper21;
    let sigmas = |cfg: &Config| {
        let g = predict_sigmas(cfg).unwrap().result.gyro.unwrap();
        let mut v = g.bias_sigma_deg_h.to_vec();
        v.extend(g.scale_factor_sigma_ppm);
        v.extend(g.misalignment_sigma_arcsec.to_array());
        v
    };
    let (e, p) = (sigmas(&ext), sigmas(&perfect));
    (e.iter().zip(&p).map(|(a, b)| a / b).fold(0.0, f64::max), ext)
}

#[test]
fn the_18_face_field_path_predicts_gyro_figures_within_1_3x_of_perfect_accelerometers() {
    // Issue 13 (a), the covariance prediction (the ideal operator: each face
    // put down at the rule's heading). Vertical half turns see a gyro
    // misalignment only relative to its accelerometer partner; the flips
    // between opposite faces see the rest.
    let (flips, cfg) = worst_gyro_sigma_ratio("operator-18-face");
    assert!(flips <= 1.3, "operator-18-face: worst gyro 1-sigma {flips:.3}x that with perfect accelerometers");
    assert!(cfg.path.steps.len() == 18 && station::path::nominal_duration_s(&compile(&cfg.path, &cfg.table)) <= 1800.0);
    use station::path::BodyAxis::{MinusX, MinusY, MinusZ, PlusX, PlusY, PlusZ};
    for up in [PlusX, MinusX, PlusY, MinusY, PlusZ, MinusZ] {
        assert_eq!(cfg.path.steps.iter().filter(|s| s.up == Some(up)).count(), 3, "{} up three times", up.name());
    }
    // The six-face path, vertical turns on every face, is far from it.
    let (six, _) = worst_gyro_sigma_ratio("operator-6-face");
    assert!(six > 2.0, "operator-6-face: {six:.3}x");
}
