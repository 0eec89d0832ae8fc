//! Golden captures (tests/data/): what a known capture gives, checked in.
//!
//! - `serial_short.bin` (+ its sidecar and `serial_short.toml`): the
//!   six-step path with short dwells from a 100 Hz unit over a link that
//!   dropped, corrupted and garbled frames (`station sim` with
//!   `[sim.faults]`).
//! - `can_short.log` (+ `can_short.toml`): a candump log of one step's
//!   turns from a 100 Hz CAN unit, with CAN frames lost on the bus (so
//!   some samples are incomplete).
//!
//! For each, `station decode --json` and `station replay` (through the
//! binary, as a user runs them) must give exactly the checked-in
//! `*.decode.json` and `*.result.json` (the result with its convergence
//! series replaced by their SHA-256, to keep the file short). Any change
//! in what a capture gives shows as a diff in review. When a change is
//! meant, rewrite the expected files and review them:
//!
//! ```sh
//! STATION_BLESS=1 cargo test --release --test golden
//! ```
//!
//! `STATION_BLESS=inputs` also regenerates the captures themselves (only
//! when the simulator is meant to change).

use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn bless() -> Option<String> {
    std::env::var("STATION_BLESS").ok().filter(|v| !v.is_empty())
}

/// The binary, run in tests/data so that the paths it records are the fixtures' own names.
fn station(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_station")).current_dir(data("")).args(args).output().expect("run station")
}

/// Compare `got` with the checked-in `expected` file (or rewrite it when blessing).
fn check(expected: &str, got: &serde_json::Value) {
    let path = data(expected);
    let text = serde_json::to_string_pretty(got).unwrap() + "\n";
    if bless().is_some() {
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (create it with STATION_BLESS=1)", path.display()));
    if want != text {
        let first = want.lines().zip(text.lines()).position(|(a, b)| a != b).unwrap_or(0);
        panic!(
            "{} differs from what the capture gives now, first at line {}:\n  expected: {}\n  got:      {}\n\
             If the change is meant: STATION_BLESS=1 cargo test --release --test golden, and review the diff.",
            path.display(),
            first + 1,
            want.lines().nth(first).unwrap_or(""),
            text.lines().nth(first).unwrap_or("")
        );
    }
}

/// `station decode --json`.
fn decode(capture: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["decode", capture, "--json"];
    args.extend_from_slice(extra);
    let o = station(&args);
    assert!(o.status.success(), "decode {capture}: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// `station replay`; the result with its convergence series by digest, and the exit code.
fn replay(capture: &str, config: &str, extra: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("result.json");
    let mut args =
        vec!["replay", capture, "--config", config, "--stage1", "none", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = station(&args);
    let code = o.status.code();
    assert!(
        matches!(code, Some(0) | Some(3)),
        "replay {capture}: exit {code:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mut r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let conv = r["run"]["convergence"].take();
    let digest = Sha256::digest(serde_json::to_vec(&conv).unwrap());
    r["run"]["convergence"] = serde_json::json!({ "sha256": format!("{digest:x}") });
    serde_json::json!({ "exit_code": code, "result": r })
}

#[test]
fn the_serial_golden_capture_decodes_and_calibrates_as_checked_in() {
    if bless().as_deref() == Some("inputs") {
        let _ = std::fs::remove_file(data("serial_short.bin"));
        let _ = std::fs::remove_file(data("serial_short.bin.json"));
        let o = station(&["sim", "--config", "serial_short.toml", "--out", "serial_short.bin"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let d = decode("serial_short.bin", &[]);
    // The link really was imperfect: the fixture exercises the bridge.
    assert!(d["lost_samples"].as_u64().unwrap() > 100 && d["crc_errors"].as_u64().unwrap() > 50, "{d}");
    check("serial_short.decode.json", &d);
    let r = replay("serial_short.bin", "serial_short.toml", &[]);
    assert!(r["result"]["run"]["link"]["bridged_samples"].as_u64().unwrap() > 0, "{}", r["result"]["run"]["link"]);
    check("serial_short.result.json", &r);
}

#[test]
fn the_can_golden_capture_decodes_and_calibrates_as_checked_in() {
    if bless().as_deref() == Some("inputs") {
        write_can_capture();
    }
    let d = decode("can_short.log", &["--can", "--sample-rate-hz", "100"]);
    assert!(d["incomplete_samples"].as_u64().unwrap() > 0, "{d}");
    check("can_short.decode.json", &d);
    let r = replay("can_short.log", "can_short.toml", &["--can"]);
    check("can_short.result.json", &r);
}

/// The CAN input: the simulated unit of `can_short.toml`, each frame lost
/// with probability 1e-3 (seeded), as `candump -l` writes it.
fn write_can_capture() {
    use rand::{RngExt, SeedableRng};
    use station_drivers::imu::can_frame::{carries_time, encode_can_sample};
    use station_drivers::imu::capture::format_candump;
    use std::io::Write;

    let cfg = station::config::Config::load(&data("can_short.toml")).unwrap();
    let mut samples = Vec::new();
    station::simrun::simulate(&cfg, &mut |s| samples.push(*s)).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut log = std::io::BufWriter::new(std::fs::File::create(data("can_short.log")).unwrap());
    let dt_us = (1e6 / cfg.imu.sample_rate_hz) as i64;
    let mut line = String::new();
    for (k, s) in samples.iter().enumerate() {
        let frames = encode_can_sample(s, cfg.interface.can.id_base, carries_time(k as u64)).unwrap();
        for f in frames.rx(1_700_000_000_000_000 + k as i64 * dt_us) {
            if rng.random_bool(1e-3) {
                continue;
            }
            line.clear();
            format_candump(&f, "can0", &mut line);
            log.write_all(line.as_bytes()).unwrap();
        }
    }
    log.flush().unwrap();
}
