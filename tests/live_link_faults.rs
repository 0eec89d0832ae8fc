//! A live run on the simulated station over a lossy link (issue "Honest
//! calibration on a real link", Done when): the default path, the IMU on a
//! pty dropping 1e-4 of its frames, corrupting 1e-4 and sending garbage
//! between frames. The run completes, every error is within 3 sigma of the
//! simulated truth, the result records what the link lost, and the replay
//! of the run's capture is bit-identical to the live result.

use std::path::PathBuf;
use std::time::Duration;

mod station_support;

use station::config::Config;
use station::result::CalibrationResult;
use station::simrun::truth;
use station_drivers::imu::capture::read_serial_capture;

use station_support::{in_dir, run_job};

fn params(r: &CalibrationResult) -> Vec<(f64, f64)> {
    let (g, a) = (r.gyro.as_ref().unwrap(), r.accel.as_ref().unwrap());
    let mut v = Vec::new();
    for k in 0..3 {
        v.push((g.bias_deg_h[k], g.bias_sigma_deg_h[k]));
        v.push((g.scale_factor_ppm[k], g.scale_factor_sigma_ppm[k]));
        v.push((a.bias_m_s2[k], a.bias_sigma_m_s2[k]));
    }
    let (m, ms) = (g.misalignment_arcsec.to_array(), g.misalignment_sigma_arcsec.to_array());
    v.extend(m.iter().zip(ms).map(|(x, s)| (*x, s)));
    v
}

#[test]
fn a_live_run_on_a_lossy_link_stays_within_its_sigmas_and_replays_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = in_dir(Config::default(), dir.path());
    cfg.sim.speedup = 200.0;
    cfg.sim.faults.drop_probability = 1e-4;
    cfg.sim.faults.corrupt_probability = 1e-4;
    cfg.sim.faults.garbage_bursts_per_min = 30.0;
    cfg.sim.faults.garbage_burst_bytes = 57;
    let rr = run_job(cfg.clone(), "SN-LOSSY", Duration::from_secs(600));
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let live: CalibrationResult =
        serde_json::from_str(&std::fs::read_to_string(PathBuf::from(rr.result_path.unwrap())).unwrap()).unwrap();

    let t = truth(&cfg);
    eprintln!("link: {}", live.run["link"]);
    eprintln!("degraded steps: {}", live.run["degraded_steps"]);
    for (i, ((est, sigma), (tv, _))) in params(&live).into_iter().zip(params(&t)).enumerate() {
        let z = (est - tv) / sigma;
        eprintln!("parameter {i}: {est} (truth {tv}), {z:+.2} sigma");
        assert!(z.abs() <= 3.0, "parameter {i}: {est} (truth {tv}) is {z:.2} sigma off");
    }
    let link = &live.run["link"];
    assert!(link["lost_samples"].as_u64().unwrap() > 100, "{link}");
    assert!(link["bridged_samples"].as_u64().unwrap() > 100, "{link}");

    // The capture holds the damaged stream; its replay is the live result.
    let capture = std::fs::read_dir(&cfg.capture.dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "bin"))
        .expect("a capture");
    let mut r = read_serial_capture(capture.clone()).unwrap();
    while r.next_sample().unwrap().is_some() {}
    let c = r.counters();
    assert!(c.crc_errors > 0 && c.lost_samples > 0 && c.bytes_skipped > 0, "{c:?}");
    let replayed = station::replay::stage2_file(&cfg, &capture).unwrap();
    assert_eq!(serde_json::to_string(&replayed.gyro).unwrap(), serde_json::to_string(&live.gyro).unwrap());
    assert_eq!(serde_json::to_string(&replayed.accel).unwrap(), serde_json::to_string(&live.accel).unwrap());
}
