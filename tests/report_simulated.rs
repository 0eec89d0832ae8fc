//! What leaves the station, on a real simulated calibration: the default
//! path on the simulated two-axis table, the engine over its samples with
//! the convergence recorder attached (as replay and run do).
//!
//! - The compensation file of the engine's result, applied to the simulated
//!   unit's raw output, removes the injected errors to within the sigmas.
//! - The HTML report opens in headless Chromium and its plots are there,
//!   with the Verification section of a verification of that result.
//!   Needs Chromium (`apt-get install -y chromium`; .ci/run installs it when
//!   missing). Without it the test fails and says so: it never passes silently.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use nalgebra::Vector3;
use station::config::Config;
use station::drivers::imu::Sample;
use station::drivers::sim::SimImu;
use station::export::{export, Compensation, Format};
use station::report::{render_with, ConvergenceRecorder, RunMeta, SpecConfig};
use station::result::CalibrationResult;
use station::simrun::{self, PathMotion, SimRun};

const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;
const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

struct Simulated {
    cfg: Config,
    samples: Vec<Sample>,
    run: SimRun,
    result: CalibrationResult,
}

fn simulated() -> &'static Simulated {
    static S: OnceLock<Simulated> = OnceLock::new();
    S.get_or_init(|| {
        let cfg = Config::default();
        let (samples, run) = simrun::simulate_to_vec(&cfg).expect("simulate the default path");
        let passes = cfg.filter.passes;
        let mut rec = ConvergenceRecorder::default();
        let mut result = station::engine::calibrate(
            &cfg.engine(),
            None,
            passes,
            |_| Ok::<_, std::convert::Infallible>(samples.iter().copied()),
            &mut |pass, ev| {
                if pass == passes {
                    rec.observe(ev);
                }
            },
        )
        .expect("calibrate");
        rec.write_into(&mut result);
        Simulated { cfg, samples, run, result }
    })
}

/// Residuals of the compensated raw output over one window, and their 1-sigma.
struct WindowCheck {
    windows: usize,
    worst_sigma: f64,
    raw_rms: [f64; 2],
    corrected_rms: [f64; 2],
}

/// Replays the simulated unit sample by sample (the same raw output the
/// engine saw) and checks, over windows of 120 s, that the compensation of
/// `result` applied to the unit's raw gyro and accelerometer output gives the
/// true angle and velocity increments to within 3 sigma of the residual
/// calibration error (from `result`'s sigmas) and the sensor noise.
fn check_compensation_on_raw_output(sim: &Simulated, result: &CalibrationResult) -> WindowCheck {
    let cfg = &sim.cfg;
    let g = result.gyro.as_ref().expect("stage-2 result");
    let a = result.accel.as_ref().expect("stage-2 result");
    let comp = Compensation::parse(&export(result, Format::Comp).expect("a compensation file")).unwrap();
    let (gyro, accel) = (comp.gyro.expect("gyro triad"), comp.accel.expect("accel triad"));
    let (PathMotion::Table(motion), _, _, _) = simrun::lay_out(cfg).unwrap() else { panic!("table path") };
    let mut imu = SimImu::new(&cfg.sim, simrun::site(&cfg.site), simrun::imu_nominal(&cfg.imu));
    let dt = imu.sample_interval_s();
    let gpulse = Vector3::from(cfg.imu.gyro_pulse_arcsec) * ARCSEC;
    let apulse = Vector3::from(cfg.imu.accel_pulse_m_s);
    let arw_rad_rt_s = cfg.sim.gyro.arw_deg_rth.to_radians() / 60.0;
    let vrw_m_s_rt_s = cfg.sim.accel.vrw_ug_rthz * 1e-6 * 9.80665;
    let sig_eps = Vector3::from(g.bias_sigma_deg_h) * DEG_H;
    let sig_dk = Vector3::from(g.scale_factor_sigma_ppm) * 1e-6;
    let sig_m = g.misalignment_sigma_arcsec.to_matrix() * ARCSEC;
    let sig_nabla = Vector3::from(a.bias_sigma_m_s2);

    // What the output owes at a time: the dither angle (not a rotation of
    // the case) and the fraction of a pulse not yet output.
    let carry = |imu: &SimImu, t: f64| {
        let (grem, arem) = imu.quantisation_residue();
        (
            Vector3::from_fn(|i, _| imu.dither_angle(i, t) - grem[i] * gpulse[i]),
            Vector3::from_fn(|i, _| -arem[i] * apulse[i]),
        )
    };
    let window = (120.0 / dt).round() as usize;
    let (mut graw, mut gtrue, mut araw, mut atrue) =
        (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
    let mut t_start = 0.0;
    let mut c_start = carry(&imu, 0.0);
    let mut out = WindowCheck { windows: 0, worst_sigma: 0.0, raw_rms: [0.0; 2], corrected_rms: [0.0; 2] };
    for (k, recorded) in sim.samples.iter().enumerate() {
        let s = imu.step(motion.as_ref());
        assert_eq!(s, *recorded, "the replayed unit is the simulated run's unit");
        graw += Vector3::from_fn(|i, _| s.gyro_counts[i] as f64).component_mul(&gpulse);
        araw += Vector3::from_fn(|i, _| s.accel_counts[i] as f64).component_mul(&apulse);
        gtrue += imu.last_truth().dtheta_rad;
        atrue += imu.last_truth().dv_m_s;
        if (k + 1) % window != 0 {
            continue;
        }
        let t = (k + 1) as f64 * dt;
        let big_t = t - t_start;
        let c_end = carry(&imu, t);
        // The unit's measured angle and velocity over the window.
        let gmeas = graw - (c_end.0 - c_start.0);
        let ameas = araw - (c_end.1 - c_start.1);
        let gerr = gyro.apply_increment(&gmeas, big_t) - gtrue;
        let aerr = accel.apply_increment(&ameas, big_t) - atrue;
        for i in 0..3 {
            let mut var = (sig_eps[i] * big_t).powi(2) + (sig_dk[i] * gtrue[i]).powi(2);
            for j in 0..3 {
                var += (sig_m[(i, j)] * gtrue[j]).powi(2);
            }
            var += arw_rad_rt_s.powi(2) * big_t;
            let sd = var.sqrt();
            out.worst_sigma = out.worst_sigma.max(gerr[i].abs() / sd);
            assert!(
                gerr[i].abs() <= 3.0 * sd,
                "gyro, window ending {t:.0} s, axis {i}: residual {:.3} arcsec vs 1-sigma {:.3} arcsec (raw error {:.1} arcsec)",
                gerr[i] / ARCSEC,
                sd / ARCSEC,
                (gmeas[i] - gtrue[i]) / ARCSEC
            );
            let sd = ((sig_nabla[i] * big_t).powi(2) + vrw_m_s_rt_s.powi(2) * big_t).sqrt();
            out.worst_sigma = out.worst_sigma.max(aerr[i].abs() / sd);
            assert!(
                aerr[i].abs() <= 3.0 * sd,
                "accel, window ending {t:.0} s, axis {i}: residual {:.2e} m/s vs 1-sigma {sd:.2e} m/s (raw error {:.2e} m/s)",
                aerr[i],
                ameas[i] - atrue[i]
            );
            out.raw_rms[0] += (gmeas[i] - gtrue[i]).powi(2);
            out.corrected_rms[0] += gerr[i].powi(2);
            out.raw_rms[1] += (ameas[i] - atrue[i]).powi(2);
            out.corrected_rms[1] += aerr[i].powi(2);
        }
        out.windows += 1;
        (graw, gtrue, araw, atrue) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        t_start = t;
        c_start = c_end;
    }
    let n = (3 * out.windows.max(1)) as f64;
    for x in out.raw_rms.iter_mut().chain(out.corrected_rms.iter_mut()) {
        *x = (*x / n).sqrt();
    }
    eprintln!(
        "{} windows of 120 s: gyro raw error {:.1} arcsec rms, compensated {:.2}; accel raw {:.2e} m/s, compensated {:.2e}; worst {:.2} sigma",
        out.windows,
        out.raw_rms[0] / ARCSEC,
        out.corrected_rms[0] / ARCSEC,
        out.raw_rms[1],
        out.corrected_rms[1],
        out.worst_sigma
    );
    out
}

/// A calibration that knows the simulated unit to within 1 sigma (the truth
/// off by +-1 sigma per parameter, navigation-grade sigmas): its
/// compensation file removes the injected errors from the raw output. This
/// checks the file and its sign convention against the simulator's own,
/// independent implementation of the error model.
#[test]
fn compensation_file_within_one_sigma_removes_the_injected_errors_from_raw_output() {
    let sim = simulated();
    let mut r = sim.run.truth.clone();
    // A paper21 result, so station.comp/1 (the truth lists the
    // extended-model errors too, all zero on this unit; station.comp/2 is
    // checked on raw output by tests/comp_extended_sim.rs).
    assert!(!sim.cfg.sim.accel.has_linear_errors());
    r.accel.as_mut().unwrap().extended = None;
    let sig = [0.003, 0.2, 0.2, 1e-5];
    let mut sign = 1.0;
    let mut off = |s: f64| {
        sign = -sign;
        s * sign
    };
    let g = r.gyro.as_mut().unwrap();
    let mut m = g.misalignment_arcsec.to_array();
    for i in 0..3 {
        g.bias_deg_h[i] += off(sig[0]);
        g.scale_factor_ppm[i] += off(sig[1]);
    }
    for x in m.iter_mut() {
        *x += off(sig[2]);
    }
    g.misalignment_arcsec = station::result::Misalignment::from_array(m);
    g.bias_sigma_deg_h = [sig[0]; 3];
    g.scale_factor_sigma_ppm = [sig[1]; 3];
    g.misalignment_sigma_arcsec = station::result::Misalignment::from_array([sig[2]; 6]);
    let a = r.accel.as_mut().unwrap();
    for i in 0..3 {
        a.bias_m_s2[i] += off(sig[3]);
    }
    a.bias_sigma_m_s2 = [sig[3]; 3];
    let c = check_compensation_on_raw_output(sim, &r);
    assert!(c.windows >= 8, "{} windows", c.windows);
    // The raw errors (hundreds of arcsec over the turns) are gone.
    assert!(c.raw_rms[0] > 20.0 * c.corrected_rms[0], "gyro: raw {:e} vs {:e}", c.raw_rms[0], c.corrected_rms[0]);
    assert!(c.raw_rms[1] > 5.0 * c.corrected_rms[1], "accel: raw {:e} vs {:e}", c.raw_rms[1], c.corrected_rms[1]);
    // And the truth itself leaves only noise: a wrong sign would not.
    let mut wrong = r.clone();
    let g = wrong.gyro.as_mut().unwrap();
    g.scale_factor_ppm = g.scale_factor_ppm.map(|x| -x);
    let bad = std::panic::catch_unwind(|| check_compensation_on_raw_output(sim, &wrong));
    assert!(bad.is_err(), "a compensation with the scale factor's sign flipped must fail the check");
}

/// The engine's own result of the simulated run: its compensation file
/// removes the injected errors to within the sigmas the engine reported.
#[test]
fn compensation_file_of_the_engine_result_removes_the_injected_errors() {
    let sim = simulated();
    let c = check_compensation_on_raw_output(sim, &sim.result);
    assert!(c.windows >= 8, "{} windows", c.windows);
    assert!(c.raw_rms[0] > 20.0 * c.corrected_rms[0], "gyro: raw {:e} vs {:e}", c.raw_rms[0], c.corrected_rms[0]);
    assert!(c.raw_rms[1] > 5.0 * c.corrected_rms[1], "accel: raw {:e} vs {:e}", c.raw_rms[1], c.corrected_rms[1]);
}

/// What `station run --stage verify` stores for the simulated run: its
/// compensation verified on a short static capture of the same unit (seed
/// 2; 60 s of alignment, 340 s of navigation), for the certificate's
/// Verification section. Its numbers are checked on the live station by
/// tests/verify_station.rs.
fn verification(sim: &Simulated) -> station::verify::station::StoredVerification {
    use station::verify::station::{RunVerification, StoredVerification, VerifiedCalibration, RUN_VERIFY_SCHEMA};
    let mut cfg = sim.cfg.clone();
    cfg.sim.seed = 2;
    cfg.verify.align_s = 60.0;
    cfg.verify.prediction_runs = 20;
    cfg.path = station::path::PathConfig {
        name: "static".into(),
        align_s: 60.0,
        steps: vec![station::path::Step {
            name: "still".into(),
            inner_deg: None,
            outer_deg: None,
            up: None,
            inner_axis: None,
            mark_axis: None,
            settle_s: 340.0,
            turns: Vec::new(),
        }],
    };
    let (samples, _) = simrun::simulate_to_vec(&cfg).expect("simulate a static capture");
    let comp = Compensation::from_result(&sim.result).unwrap();
    let with_comp = station::verify::verify_samples(&cfg, Some(comp), samples.iter().copied()).unwrap();
    let without_comp = station::verify::verify_samples(&cfg, None, samples.iter().copied()).unwrap();
    let noise = station::noise::dwell::RunNoise::measure(&cfg, samples.iter().copied());
    StoredVerification {
        run: 2,
        ended: Some("2026-01-02T00:07:00.000Z".into()),
        verification: RunVerification {
            schema: RUN_VERIFY_SCHEMA.into(),
            verified: VerifiedCalibration {
                run: 1,
                station: "sim".into(),
                started: "2026-01-01T00:00:00.000Z".into(),
                ended: Some("2026-01-01T00:27:00.000Z".into()),
                stage1: None,
            },
            recorded_s: samples.len() as f64 / cfg.imu.sample_rate_hz,
            with_comp,
            without_comp,
            noise,
        },
    }
}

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
fn html_report_of_a_simulated_run_renders_in_headless_chromium_with_its_plots() {
    let bin = chromium();
    let sim = simulated();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report_simulated");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("result.json"), sim.result.to_json_pretty()).unwrap();
    let mut meta = RunMeta::default();
    meta.push("Run", "simulated (default station.toml, seed 1)");
    let verified = verification(sim);
    let rep = render_with(&sim.result, &SpecConfig::default(), &meta, Some(&verified)).unwrap();
    let html = dir.join("report.html");
    std::fs::write(&html, &rep.html).unwrap();
    let url = format!("file://{}", html.display());
    let profile = tempfile::tempdir().unwrap();

    let out = headless(&bin, profile.path(), &["--dump-dom"], &url);
    assert!(out.status.success(), "chromium --dump-dom failed: {}", String::from_utf8_lossy(&out.stderr));
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(dom.contains("Calibration certificate"), "Chromium did not load the report:\n{dom:.2000}");
    // Figures 2-4, the accelerometer bias, the velocity residuals; the
    // verification's position error with and without the compensation.
    assert_eq!(rep.figures.len(), 7, "{:?}", rep.figures.iter().map(|f| &f.file).collect::<Vec<_>>());
    assert_eq!(dom.matches("<figure").count(), rep.figures.len(), "every figure in the DOM");
    assert_eq!(dom.matches("<svg").count(), rep.figures.len(), "every plot parsed as inline SVG");
    assert!(dom.matches("<polygon").count() >= 15, "a 1-sigma band per parameter");
    assert!(dom.matches("<polyline").count() >= 15, "an estimate line per parameter");
    assert!(dom.matches("<circle").count() >= 100, "velocity residual points");
    assert!(dom.matches("<text").count() >= 100, "axis labels as SVG text");
    assert!(dom.contains("Observability per step"));
    // The Verification section, as Chromium parsed it.
    assert!(dom.contains("<h2 id=\"verification\">Verification</h2>"), "no Verification section in the DOM");
    assert!(dom.contains("the stage-2 compensation of run 1"));
    assert!(dom.contains("Drift rate (nmi/h)") && dom.contains("Without compensation"));
    assert!(dom.contains("id=\"verification-verdict\"") && dom.contains("Rule: PASS when the drift"));
    assert!(dom.contains("Noise of the capture") && dom.contains("ARW (deg/sqrt(h))"));
    for fig in ["fig-verify_position_error", "fig-verify_position_error_no_comp"] {
        let at = dom.find(&format!("<figure id=\"{fig}\">")).unwrap_or_else(|| panic!("{fig} not in the DOM"));
        let figure = &dom[at..at + dom[at..].find("</figure>").expect("the figure ends")];
        assert!(figure.contains("<svg") && figure.contains("<polyline"), "{fig}: no inline SVG plot");
    }
    assert!(dom.contains("drift rate"), "the position-error plots' legend as SVG text");

    let png = dir.join("report.png");
    let shot = format!("--screenshot={}", png.display());
    let out = headless(&bin, profile.path(), &[&shot, "--window-size=1200,2600"], &url);
    assert!(out.status.success(), "chromium --screenshot failed: {}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).expect("screenshot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), (1200, 2600));
    // A blank page compresses to a few kB; plots and tables do not.
    assert!(bytes.len() > 50_000, "screenshot is {} bytes: nearly blank?", bytes.len());
}
