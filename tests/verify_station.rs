//! `station run --stage verify` on the simulated station (docs/verify.md,
//! "On the station"): stage 2 on the default path, then the verification of
//! its compensation on a static capture recorded live, stored with the run
//! and shown on the certificate.
//!
//! The rule for a short but meaningful verification: the alignment
//! (verify.align_s, default 600 s) must be long enough that the heading
//! error the gyro noise leaves, an equivalent east bias of
//! ARW / sqrt(align_s) = 0.005 deg/h at 0.002 deg/sqrt(h), stays well below
//! the uncompensated unit's 0.05 deg/h of bias. Both errors then grow the
//! same way (R eps (t - sin(w_s t) / w_s), cubic at first), so their ratio
//! does not need a long navigation, only one long enough for the raw unit's
//! error to stand well above the absorbers' bounded vibration: 10 minutes
//! (measured: CEP 0.9 m with the compensation, 18.6 m without; drift 0.015
//! against 0.27 nmi/h; another live run 0.055 against 0.26). So
//! duration_s = 1200 s (10 min + 10 min), at the simulator's top speedup
//! (1000).

#[path = "station_support/mod.rs"]
mod station_support;

use std::time::Duration;

use station::config::Config;
use station::control::{Hub, RunResult, Stage};
use station::daemon::{JobSpec, Station};
use station::result::UnitIdent;
use station::store::Store;
use station::verify::station::RunVerification;
use tokio_util::sync::CancellationToken;

fn run(cfg: &Config, stage: Stage) -> RunResult {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let unit = UnitIdent { model: cfg.imu.model.clone(), serial_number: cfg.imu.serial_number.clone() };
    rt.block_on(async move {
        let (hub, _cmds) = Hub::new();
        let station = Station::open(cfg.clone(), hub).unwrap();
        let run = station.run_job(
            JobSpec { stage, mode: None, unit, operator: None },
            CancellationToken::new(),
            CancellationToken::new(),
        );
        tokio::time::timeout(Duration::from_secs(300), run).await.expect("the run hangs")
    })
}

#[test]
fn stage2_then_verify_on_the_simulated_station_stores_the_verification_and_the_certificate_shows_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = station_support::in_dir(Config::default(), dir.path());
    cfg.sim.speedup = 1000.0;
    cfg.verify.duration_s = 1200.0;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());

    // Nothing to verify yet: refused at the start, saying what to do.
    let refused = run(&cfg, Stage::Verify);
    assert_eq!(refused.status, "failed");
    let why = refused.reason.unwrap_or_default();
    assert!(why.contains("no stored stage-2 calibration of 'SN0001'") && why.contains("`station run`"), "{why}");
    assert!(refused.capture_path.is_none(), "refused before any recording: {:?}", refused.capture_path);

    let stage2 = run(&cfg, Stage::Gyro);
    assert_eq!(stage2.status, "completed", "{:?}", stage2.reason);
    let verify = run(&cfg, Stage::Verify);
    assert_eq!(verify.status, "completed", "{:?}", verify.reason);

    // Stored with the run.
    let store = Store::open(&cfg.store.database).unwrap();
    let rec = store.get(verify.run).unwrap();
    assert_eq!(rec.summary.stage, "verify");
    assert!(rec.capture_sha256.is_some(), "the raw capture is recorded as for the other stages");
    let result: station::result::CalibrationResult = serde_json::from_value(rec.result.unwrap()).unwrap();
    let v = RunVerification::of_result(&result).expect("run.verification");
    assert_eq!(v.verified.run, stage2.run);
    assert!((v.recorded_s - 1200.0).abs() < 60.0, "recorded {} s", v.recorded_s);
    let (w, wo) = (&v.with_comp.metrics, &v.without_comp.metrics);
    assert!(v.with_comp.compensated && !v.without_comp.compensated);
    assert!((w.duration_s - 600.0).abs() < 30.0, "navigated {} s", w.duration_s);
    eprintln!(
        "drift {:.4} nmi/h with the compensation, {:.4} without ({:.1} x); CEP {:.1} / {:.1} m; predicted {:?}",
        w.drift_nmi_h,
        wo.drift_nmi_h,
        v.improvement(),
        w.cep_m,
        wo.cep_m,
        v.with_comp.prediction.as_ref().map(|p| p.drift_nmi_h_interval)
    );
    // The 5x of the offline acceptance test (tests/verify_nav.rs, fixed
    // seeds) holds here for what the calibration's sigmas predict: a live
    // run's compensation is one draw of its residual errors, and the
    // prediction's own 95 % range allows a measured ratio below 5 (CI saw
    // 0.055 against 0.259 nmi/h, 4.7x, with 0.055 inside 0.010-0.068). So the
    // measured drift must pass the station's verdict (below), the predicted
    // median must be 5x under the uncompensated drift, and the uncompensated
    // drift must stand above everything the prediction allows.
    let p = v.with_comp.prediction.as_ref().expect("a prediction from the result's sigmas");
    assert!(w.drift_nmi_h > 0.0 && w.drift_nmi_h < wo.drift_nmi_h, "{} vs {}", w.drift_nmi_h, wo.drift_nmi_h);
    assert!(5.0 * p.drift_nmi_h_median <= wo.drift_nmi_h, "predicted {} vs {}", p.drift_nmi_h_median, wo.drift_nmi_h);
    assert!(
        wo.drift_nmi_h > p.drift_nmi_h_interval[1],
        "uncompensated {} within {:?}",
        wo.drift_nmi_h,
        p.drift_nmi_h_interval
    );
    // The verdict is one-sided, as the station's rule is: a drift below the
    // 2.5 % bound passes ("the sigmas are pessimistic"). A live run is one
    // draw, timed by the scheduler, so one run falls below that bound one
    // time in 40 (CI saw 0.0088 nmi/h under a 0.0090 bound). Whether the sigmas
    // are pessimistic is checked on both sides over fixed seeds, in
    // tests/verify_nav.rs; here the flag must only agree with the interval.
    assert!(v.passed(), "{}", v.rule_text());
    let [lo, hi] = p.drift_nmi_h_interval;
    assert_eq!(v.with_comp.within_prediction, Some(lo <= w.drift_nmi_h && w.drift_nmi_h <= hi));
    assert!(verify.spec_failures.is_empty(), "a verification that passes is in spec: {:?}", verify.spec_failures);
    let arw = v.noise.measured_arw_deg_rth.expect("the capture's ARW");
    assert!(arw.iter().all(|a| (a / cfg.sim.gyro.arw_deg_rth - 1.0).abs() < 0.5), "ARW {arw:?}");

    // The certificate of the stage-2 run has the section; so has the verify run's.
    for id in [stage2.run, verify.run] {
        let src = station::cli::source::source_in(&store, id, None, &cfg.spec).unwrap();
        let sv = src.verification.as_ref().expect("the verification found for the certificate");
        assert_eq!((sv.run, sv.verification.verified.run), (verify.run, stage2.run));
        let rep = station::report::render_with(&src.result, &src.spec, &src.meta, Some(sv)).unwrap();
        assert!(rep.html.contains("<h2 id=\"verification\">Verification</h2>"));
        assert!(rep.html.contains(&format!("the stage-2 compensation of run {}", stage2.run)));
        assert!(rep.html.contains("id=\"fig-verify_position_error_no_comp\""));
        assert!(rep.markdown.contains("| Drift rate (nmi/h) |"));
    }
}

#[test]
fn a_verification_too_short_for_its_alignment_is_refused_naming_the_key() {
    let text = "[verify]\nalign_s = 600\nduration_s = 700\n";
    let e = Config::from_toml_str(text, std::path::Path::new("station.toml")).unwrap_err().to_string();
    assert!(e.contains("verify.duration_s") && e.contains("900 s or more"), "{e}");
    let ok = "[verify]\nalign_s = 600\nduration_s = 900\n";
    assert!(Config::from_toml_str(ok, std::path::Path::new("station.toml")).is_ok());
    assert_eq!(Config::default().verify.duration_s, 1800.0);
}
