//! `station decode` on generated captures with known faults, through the built binary.

use std::path::Path;
use std::process::Command;

use station::drivers::imu::frame::{encode_frame, encode_sample};
use station::drivers::imu::{status, Sample};

fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_station"))
}

fn decode_json(path: &Path, extra: &[&str]) -> serde_json::Value {
    let out = station().arg("decode").arg(path).args(extra).arg("--json").output().unwrap();
    assert!(out.status.success(), "decode failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "one JSON object on one line: {text}");
    serde_json::from_str(&text).unwrap()
}

fn sample(i: u32, t0_us: u32, dt_us: u32) -> Sample {
    Sample {
        seq: (i as u16).wrapping_add(65000),
        t_us: t0_us.wrapping_add(i * dt_us),
        gyro_counts: [(i % 50) as i32, -((i % 30) as i32), 3],
        accel_counts: [0, 1, 981],
        temp_centi_c: 2500,
        status: status::NOMINAL,
    }
}

/// Known faults in a 2000 Hz stream whose clock wraps: the expected counters
/// follow from the ICD section 1 definitions by construction.
#[test]
fn serial_capture_with_known_faults() {
    let n = 20_000u32;
    let (t0, dt) = (u32::MAX - 3_000_000, 500);
    let corrupt = [1000u32, 5000, 12_345];
    let dropped = [2000u32, 2001, 2002, 9000, 15_000];
    let wrong_len = [7000u32];
    let unknown_type_after = 3000u32;
    let mut bytes = vec![0x00, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66];
    for i in 0..n {
        let mut f = encode_sample(&sample(i, t0, dt));
        if corrupt.contains(&i) {
            f[21] ^= 0x01;
        }
        if wrong_len.contains(&i) {
            f[3] = 30;
        }
        if !dropped.contains(&i) {
            bytes.extend_from_slice(&f);
        }
        if i == unknown_type_after {
            encode_frame(0x05, b"vendor status", &mut bytes).unwrap();
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("faults.bin");
    std::fs::write(&path, &bytes).unwrap();

    let v = decode_json(&path, &[]);
    let bad = (corrupt.len() + wrong_len.len()) as u64;
    assert_eq!(v["frames"], u64::from(n) - bad - dropped.len() as u64);
    assert_eq!(v["crc_errors"], corrupt.len() as u64);
    assert_eq!(v["len_errors"], wrong_len.len() as u64);
    assert_eq!(v["lost_samples"], bad + dropped.len() as u64);
    assert_eq!(v["resyncs"], 1 + bad, "leading garbage, then each bad frame");
    assert_eq!(v["bytes_skipped"], 7 + 40 * bad);
    assert_eq!(v["other_frames"], 1);
    assert_eq!(v["input_bytes"], bytes.len() as u64);
    // The clock wraps ~1.5 s in; duration is first to last sample.
    let duration = v["duration_s"].as_f64().unwrap();
    assert!((duration - f64::from(n - 1) * 500e-6).abs() < 1e-9, "{duration}");
    let rate = v["sample_rate_hz"].as_f64().unwrap();
    assert!((rate - 2000.0).abs() < 1e-6, "{rate}");
    assert_eq!(v["first_seq"], 65000);
    assert_eq!(v["last_seq"], u64::from((n as u16).wrapping_add(65000).wrapping_sub(1)));

    // The text form carries the same numbers.
    let out = station().arg("decode").arg(&path).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for key in ["frames", "crc_errors", "len_errors", "lost_samples", "resyncs", "bytes_skipped"] {
        let line =
            text.lines().find(|l| l.split_whitespace().next() == Some(key)).unwrap_or_else(|| panic!("{key}: {text}"));
        assert_eq!(line.split_whitespace().nth(1).unwrap(), v[key].to_string(), "{key}");
    }
    assert!(text.contains("duration_s") && text.contains("sample_rate_hz"), "{text}");
}

#[test]
fn empty_capture_decodes_to_zeros() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.bin");
    std::fs::write(&path, b"").unwrap();
    let v = decode_json(&path, &[]);
    for key in ["frames", "crc_errors", "len_errors", "lost_samples", "resyncs", "bytes_skipped"] {
        assert_eq!(v[key], 0, "{key}");
    }
    assert_eq!(v["duration_s"], 0.0);
    assert!(v["sample_rate_hz"].is_null());
}

#[test]
fn missing_or_unreadable_capture_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.bin");
    let out = station().arg("decode").arg(&missing).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope.bin") && err.contains("No such file"), "{err}");
    assert!(out.stdout.is_empty());

    let out = station().arg("decode").arg(dir.path()).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("directory"), "{err}");
}

/// A candump log at 500 Hz with known faults (ICD section 2 counters).
fn candump_with_faults(n: u64) -> (String, u64) {
    use station::drivers::imu::can::{carries_time, encode_can_sample};
    use station::drivers::imu::capture::format_candump;
    let rx0 = 1_700_000_000_000_000i64;
    let mut log = String::new();
    let mut emitted = 0;
    for k in 0..n {
        let s = Sample {
            seq: k as u16,
            t_us: (k as u32).wrapping_mul(2000).wrapping_add(u32::MAX - 1_000_000),
            gyro_counts: [k as i32, 2, 3],
            accel_counts: [4, 5, 6],
            temp_centi_c: 2000,
            status: status::NOMINAL,
        };
        // 300 samples missing outright (more than one 8-bit wrap).
        if (1000..1300).contains(&k) {
            continue;
        }
        let frames = encode_can_sample(&s, 0x180, carries_time(k)).unwrap();
        for (i, f) in frames.rx(rx0 + k as i64 * 2000).enumerate() {
            // One data frame missing from two samples.
            if (k == 100 && i == 1) || (k == 2000 && i == 0) {
                continue;
            }
            format_candump(&f, "can0", &mut log);
        }
        if k == 10 || k == 20 || k == 2500 {
            log.push_str("(1700000000.0) can0 garbage line\n");
        }
        emitted += 1;
    }
    (log, emitted)
}

#[test]
fn can_capture_with_known_faults() {
    let n = 3000;
    let (log, present) = candump_with_faults(n);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("faults.log");
    std::fs::write(&path, log).unwrap();
    let v = decode_json(&path, &["--can"]);
    assert_eq!(v["frames"], present - 2);
    assert_eq!(v["incomplete_samples"], 2);
    assert_eq!(v["lost_samples"], 302);
    assert_eq!(v["bad_lines"], 3);
    for key in ["crc_errors", "len_errors", "resyncs", "bytes_skipped"] {
        assert_eq!(v[key], 0, "{key}");
    }
    let duration = v["duration_s"].as_f64().unwrap();
    assert!((duration - (n - 1) as f64 * 2000e-6).abs() < 1e-9, "{duration}");
    let rate = v["sample_rate_hz"].as_f64().unwrap();
    assert!((rate - 500.0).abs() < 1e-6, "{rate}");

    // With a sidecar that says candump, --can is not needed.
    let meta = station::drivers::imu::capture::CaptureMeta::new(
        station::drivers::imu::capture::UnitInfo { model: "RLG-IMU".into(), serial_number: "SN1".into() },
        "d",
        station::drivers::imu::capture::CaptureInterface::Can { interface: "can0".into(), id_base: 0x180 },
    );
    let side = station::drivers::imu::capture::sidecar_path(&path);
    std::fs::write(&side, serde_json::to_string(&meta).unwrap()).unwrap();
    assert_eq!(decode_json(&path, &[])["lost_samples"], 302);
}
