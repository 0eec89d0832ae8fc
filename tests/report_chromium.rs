//! The HTML report opens in headless Chromium and its plots are there:
//! Chromium parses the file, and the DOM it dumps holds every figure's SVG
//! with its drawn elements; a screenshot renders.
//!
//! Needs Chromium (`apt-get install -y chromium`; .ci/run installs it when
//! missing). Without it this test fails and says so: it never passes silently.

mod report_support;

use std::path::{Path, PathBuf};
use std::process::Command;

use station::report::{render, RunMeta, SpecConfig};

fn chromium() -> PathBuf {
    if let Ok(p) = std::env::var("STATION_CHROMIUM") {
        return PathBuf::from(p);
    }
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        if let Ok(out) = Command::new("sh").arg("-c").arg(format!("command -v {name}")).output() {
            let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if out.status.success() && !p.is_empty() {
                return PathBuf::from(p);
            }
        }
    }
    panic!(
        "Chromium is not installed: this test renders the HTML report in headless Chromium. \
         Install it with `apt-get update && apt-get install -y chromium` (or set STATION_CHROMIUM to the binary)."
    );
}

fn headless(bin: &Path, profile: &Path, extra: &[&str], url: &str) -> std::process::Output {
    let mut cmd = Command::new("timeout");
    cmd.arg("120").arg(bin).args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
    ]);
    cmd.arg(format!("--user-data-dir={}", profile.display()));
    cmd.args(extra).arg(url);
    cmd.output().expect("run chromium")
}

#[test]
fn html_report_renders_in_headless_chromium_with_its_plots() {
    let bin = chromium();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report_chromium");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let result = report_support::synthetic_run(7);
    let rep = render(&result, &SpecConfig::default(), &RunMeta::default()).unwrap();
    let html = dir.join("report.html");
    std::fs::write(&html, &rep.html).unwrap();
    let url = format!("file://{}", html.display());
    let profile = tempfile::tempdir().unwrap();

    let out = headless(&bin, profile.path(), &["--dump-dom"], &url);
    assert!(out.status.success(), "chromium --dump-dom failed: {}", String::from_utf8_lossy(&out.stderr));
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(dom.contains("Calibration certificate"), "Chromium did not load the report:\n{dom:.2000}");
    let figures = dom.matches("<figure").count();
    let svgs = dom.matches("<svg").count();
    assert_eq!(figures, rep.figures.len(), "every figure in the DOM");
    assert_eq!(svgs, rep.figures.len(), "every plot parsed as inline SVG");
    // Drawn content: a 1-sigma band per parameter panel (15), lines, residual points.
    assert!(dom.matches("<polygon").count() >= 15, "1-sigma bands");
    assert!(dom.matches("<polyline").count() >= 15, "estimate lines");
    assert!(dom.matches("<circle").count() >= 100, "residual points");
    assert!(dom.matches("<text").count() >= 100, "axis labels as SVG text");

    let png = dir.join("report.png");
    let shot = format!("--screenshot={}", png.display());
    let out = headless(&bin, profile.path(), &[&shot, "--window-size=1200,2400"], &url);
    assert!(out.status.success(), "chromium --screenshot failed: {}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).expect("screenshot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // Width and height from the IHDR chunk.
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), (1200, 2400));
    // A blank page compresses to a few kB; plots and tables do not.
    assert!(bytes.len() > 50_000, "screenshot is {} bytes: nearly blank?", bytes.len());
}
