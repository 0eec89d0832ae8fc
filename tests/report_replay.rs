//! The chain a user runs: a simulated capture, `station replay` (which
//! records the convergence history into the result), `station report` and
//! `station results export` on the result file.

use std::path::Path;
use std::process::Command;

use station::report::Convergence;
use station::result::CalibrationResult;

fn station(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_station")).current_dir(dir).args(args).output().expect("run station");
    assert!(out.status.success(), "station {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn replayed_result_carries_its_convergence_and_makes_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("station.toml"), "").unwrap();
    station(d, &["sim", "--out", "cap.bin"]);
    station(d, &["replay", "cap.bin", "--config", "station.toml", "--out", "r.json", "--quiet"]);
    let text = std::fs::read_to_string(d.join("r.json")).unwrap();
    let r: CalibrationResult = serde_json::from_str(&text).unwrap();
    let c = Convergence::from_result(&r).unwrap().expect("run.convergence in the replayed result");
    assert!(c.t_s.len() > 100 && c.t_s.len() <= 601, "{} points", c.t_s.len());
    assert_eq!(c.parameters.len(), 15);
    assert!(!c.steps.is_empty(), "step boundaries recorded");
    assert!(c.velocity_residuals.as_ref().is_some_and(|v| v.t_s.len() > 50), "velocity residuals recorded");
    // The history ends at the last pass's final estimate, close to the result.
    let last = c.param("gyro.scale_factor.y").unwrap().value.last().unwrap().unwrap();
    let g = r.gyro.as_ref().unwrap();
    assert!(
        (last - g.scale_factor_ppm[1]).abs() < 3.0 * g.scale_factor_sigma_ppm[1],
        "{last} vs {}",
        g.scale_factor_ppm[1]
    );

    // Deterministic: a second replay gives the same bytes.
    station(d, &["replay", "cap.bin", "--config", "station.toml", "--out", "r2.json", "--quiet"]);
    assert!(text == std::fs::read_to_string(d.join("r2.json")).unwrap(), "replay is not byte-identical");

    let out = station(d, &["report", "r.json", "--out", "rep"]);
    assert!(out.contains("rep/report.html"));
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    assert_eq!(html.matches("<svg").count(), 5, "figures 2-4, accelerometer bias, velocity residuals");
    assert!(html.contains("Observability per step"));
    let csv = station(d, &["results", "export", "r.json", "--format", "csv"]);
    assert_eq!(csv.lines().count(), 16);
}
