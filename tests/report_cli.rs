//! The user's commands on a run store: `station report RUN`, `station results
//! export RUN --format ...`, `station results history SERIAL`.

mod report_support;

use std::path::Path;
use std::process::Command;

use station::export::{parse_csv, Compensation};
use station::result::CalibrationResult;
use station::store::{NewRun, RunStatus, Store};

fn station(dir: &Path, args: &[&str]) -> (bool, String, String) {
    let (code, out, err) = station_code(dir, args);
    (code == Some(0), out, err)
}

fn station_code(dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_station")).current_dir(dir).args(args).output().expect("run station");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A store with three calibrations of SN0001 (the third with a moved x gyro
/// bias) and one of SN0002.
fn setup(dir: &Path) {
    std::fs::write(dir.join("station.toml"), "[store]\ndatabase = \"runs.db\"\n").unwrap();
    let store = Store::open(&dir.join("runs.db")).unwrap();
    let add = |serial: &str, r: &CalibrationResult| {
        let id = store
            .begin(&NewRun {
                model: "RLG-IMU".into(),
                serial_number: serial.into(),
                stage: "gyro".into(),
                mode: "table".into(),
                config_toml: "[spec.gyro_bias_deg_h]\nmax_abs = 0.5\nmax_sigma = 0.001\n".into(),
                config_digest: "feedbeef".into(),
                capture_path: None,
                operator: None,
            })
            .unwrap();
        store.finish(id, &RunStatus::Completed, Some(&r.to_json_pretty()), None).unwrap();
        // started is RFC 3339 to the millisecond: keep the runs apart.
        std::thread::sleep(std::time::Duration::from_millis(5));
        id
    };
    let a = report_support::synthetic_run(1);
    let mut b = report_support::synthetic_run(2);
    let mut c = report_support::synthetic_run(3);
    // Same unit, calibration noise only: within the combined uncertainty.
    let gb = b.gyro.as_mut().unwrap();
    gb.bias_deg_h = a.gyro.as_ref().unwrap().bias_deg_h;
    gb.bias_deg_h[0] += 0.004; // 0.94 combined sigma (0.003 each)
    let gc = c.gyro.as_mut().unwrap();
    gc.bias_deg_h = gb.bias_deg_h;
    gc.bias_deg_h[0] += 0.02; // 4.7 combined sigma
    for (serial, r) in [("SN0001", &a), ("SN0001", &b), ("SN0002", &a), ("SN0001", &c)] {
        let mut r = r.clone();
        r.imu.serial_number = serial.into();
        add(serial, &r);
    }
}

#[test]
fn history_flags_the_parameter_that_moved() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path());
    let (ok, out, err) = station(dir.path(), &["results", "history", "SN0001", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["calibrations"].as_array().unwrap().len(), 3);
    let moves = v["moves"].as_array().unwrap();
    let ids: Vec<&str> = moves.iter().map(|m| m["parameter"].as_str().unwrap()).collect();
    assert!(ids.contains(&"gyro.bias.x"), "{ids:?}");
    let m = moves.iter().find(|m| m["parameter"] == "gyro.bias.x").unwrap();
    assert_eq!(m["from_run"], "2");
    assert_eq!(m["to_run"], "4");
    assert!(m["ratio"].as_f64().unwrap() > 3.0);
    // The 0.94-sigma step between runs 1 and 2 is not flagged.
    assert!(!moves.iter().any(|m| m["parameter"] == "gyro.bias.x" && m["to_run"] == "2"));
    let plot = dir.path().join(v["plot"].as_str().unwrap());
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.contains("<svg") && svg.contains("eps_x"));

    let (ok, out, err) = station(dir.path(), &["results", "history", "SN0001"]);
    assert!(ok, "{err}");
    assert!(out.contains("* moved") && out.contains("Trend plot:"), "{out}");
    assert!(out.contains("3 * sqrt(sigma_a^2 + sigma_b^2)"), "the rule is stated: {out}");

    let (ok, _, err) = station(dir.path(), &["results", "history", "NOPE"]);
    assert!(!ok && err.contains("no calibration of 'NOPE'"), "{err}");
}

#[test]
fn export_every_format_from_the_store_and_from_a_file() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path());
    let (ok, json, err) = station(dir.path(), &["results", "export", "1", "--format", "json"]);
    assert!(ok, "{err}");
    let r: CalibrationResult = serde_json::from_str(&json).unwrap();
    assert_eq!(r.imu.serial_number, "SN0001");
    std::fs::write(dir.path().join("r.json"), &json).unwrap();

    let (ok, csv, err) = station(dir.path(), &["results", "export", "1", "--format", "csv"]);
    assert!(ok, "{err}");
    assert_eq!(parse_csv(&csv).unwrap().len(), 15);

    let (ok, out, err) = station(dir.path(), &["results", "export", "r.json", "--format", "comp", "--out", "u.comp"]);
    assert!(ok, "{err}");
    assert!(out.contains("u.comp"));
    let comp = Compensation::parse(&std::fs::read_to_string(dir.path().join("u.comp")).unwrap()).unwrap();
    assert_eq!(comp, Compensation::from_result(&r).unwrap());

    let (ok, _, err) = station(dir.path(), &["results", "export", "99", "--format", "csv"]);
    assert!(!ok && err.contains("99"), "{err}");
    let (ok, _, _) = station(dir.path(), &["results", "export", "1", "--format", "xml"]);
    assert!(!ok);
}

#[test]
fn report_of_a_stored_run_uses_its_config_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path());
    let (code, out, err) =
        station_code(dir.path(), &["report", "2", "--out", "rep", "--operator", "A. Tester", "--station", "Lab 3"]);
    // The certificate is written, and the exit code says it failed (README, "Exit codes").
    assert_eq!(code, Some(3), "{err}");
    assert!(out.contains("rep/report.html"), "{out}");
    let html = std::fs::read_to_string(dir.path().join("rep/report.html")).unwrap();
    // The snapshot's spec asks for 0.001 deg/h: the 0.003 deg/h biases fail.
    assert_eq!(html.matches("<td>FAIL (sigma)</td>").count(), 3);
    assert!(html.contains("feedbeef") && html.contains("<td>Run id</td><td>2</td>"));
    // The run recorded no operator: the flag's stands in. It recorded its
    // station (the host's name): that stands, and the flag is refused aloud.
    assert!(html.contains("<td>Operator</td><td>A. Tester</td>"));
    assert_eq!(html.matches("<td>Operator</td>").count(), 1, "no second, empty operator row");
    let host = station::config::host_name();
    assert!(html.contains(&format!("<td>Station</td><td>{host}</td>")), "the recorded station");
    assert_eq!(html.matches("<td>Station</td>").count(), 1, "one station row");
    assert!(err.contains("the run recorded station") && err.contains("Lab 3"), "{err}");
    assert!(out.contains("FAIL"));
    let md = std::fs::read_to_string(dir.path().join("rep/report.md")).unwrap();
    assert!(md.contains("![Figure 1"));
    assert!(dir.path().join("rep/gyro_bias.svg").exists());

    // --config is the station's config (it finds the store); it does not
    // judge the run. --spec FILE does: by that file's [spec], here the
    // defaults, which the run passes.
    let (code, _, err) = station_code(dir.path(), &["report", "2", "--out", "rep2", "--config", "station.toml"]);
    assert_eq!(code, Some(3), "still judged by the snapshot: {err}");
    std::fs::write(dir.path().join("defaults.toml"), "").unwrap();
    let (code, out, err) = station_code(dir.path(), &["report", "2", "--out", "rep3", "--spec", "defaults.toml"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("PASS"), "{out}");
    let html3 = std::fs::read_to_string(dir.path().join("rep3/report.html")).unwrap();
    assert_eq!(html3.matches("<td>FAIL (sigma)</td>").count(), 0);
    std::fs::write(dir.path().join("broken.toml"), "[spec\n").unwrap();
    let (code, _, err) = station_code(dir.path(), &["report", "2", "--out", "rep4", "--spec", "broken.toml"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--spec broken.toml"), "{err}");
    // The compensation file alike: refused by the snapshot's spec, written by --spec's.
    let (ok, _, err) = station(dir.path(), &["results", "export", "2", "--format", "comp"]);
    assert!(!ok && err.contains("no compensation file from this result"), "{err}");
    let (ok, comp, err) =
        station(dir.path(), &["results", "export", "2", "--format", "comp", "--spec", "defaults.toml"]);
    assert!(ok, "{err}");
    assert!(!comp.contains("WRITTEN WITH --force"), "{comp}");

    // A result file with the current config's (default) spec passes.
    let (ok, json, _) = station(dir.path(), &["results", "export", "2", "--format", "json"]);
    assert!(ok);
    std::fs::write(dir.path().join("two.json"), json).unwrap();
    let (ok, out, err) = station(dir.path(), &["report", "two.json"]);
    assert!(ok, "{err}");
    assert!(out.contains("var/reports/two/report.html") && out.contains("PASS"), "{out}");
}

/// An extended-model calibration (filter.model = "extended") of SN0003,
/// twice: the second with the y accelerometer's x offset moved by 0.5 mm
/// and the z accelerometer's z offset unobservable (null).
fn setup_extended(dir: &Path) -> (i64, i64) {
    use station::result::{AccelExtended, LeverArms, LowerMisalignment};
    std::fs::write(dir.join("station.toml"), "[store]\ndatabase = \"runs.db\"\n").unwrap();
    let store = Store::open(&dir.join("runs.db")).unwrap();
    let mut a = report_support::synthetic_run(1);
    a.imu.serial_number = "SN0003".into();
    a.accel.as_mut().unwrap().extended = Some(AccelExtended {
        scale_factor_ppm: [150.0, -220.0, 280.0],
        scale_factor_sigma_ppm: [0.6; 3],
        misalignment_arcsec: LowerMisalignment { yx: 31.0, zx: -45.0, zy: 58.0 },
        misalignment_sigma_arcsec: LowerMisalignment { yx: 0.56, zx: 0.53, zy: 0.73 },
        lever_arms_m: LeverArms { y: [0.012, 0.004, -0.003], z: [-0.006, 0.015, 0.011] },
        lever_arms_sigma_m: LeverArms { y: [1e-4; 3], z: [1e-4; 3] },
        time_delay_s: 2.0e-4,
        time_delay_sigma_s: 1.4e-5,
    });
    let mut b = a.clone();
    let x = b.accel.as_mut().unwrap().extended.as_mut().unwrap();
    x.lever_arms_m.y[0] += 5e-4; // 3.5 combined sigma
    x.lever_arms_m.z[2] = f64::NAN;
    let mut ids = Vec::new();
    for r in [&a, &b] {
        let id = store
            .begin(&NewRun {
                model: "RLG-IMU".into(),
                serial_number: "SN0003".into(),
                stage: "gyro".into(),
                mode: "field".into(),
                config_toml: "[filter]\nmodel = \"extended\"\n".into(),
                config_digest: "feedbeef".into(),
                capture_path: None,
                operator: None,
            })
            .unwrap();
        store.finish(id, &RunStatus::Completed, Some(&r.to_json_pretty()), None).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(5));
        ids.push(id);
    }
    (ids[0], ids[1])
}

/// The extended model's families (accelerometer scale factor,
/// misalignment, size effect, delay) in the CSV, the history and the
/// compensation file, with their sigmas; an unobservable component stays
/// marked as such (empty in the CSV, null and "unobservable" in the
/// history, and no compensation file).
#[test]
fn csv_history_and_comp_carry_the_extended_families() {
    let dir = tempfile::tempdir().unwrap();
    let (first, second) = setup_extended(dir.path());
    let (ok, csv, err) = station(dir.path(), &["results", "export", &second.to_string(), "--format", "csv"]);
    assert!(ok, "{err}");
    let rows = parse_csv(&csv).unwrap();
    // 15 + accel scale factor 3, misalignment 3, size effect 6, delay 1.
    assert_eq!(rows.len(), 15 + 13, "{csv}");
    let row = |name: &str, key: &str| {
        rows.iter()
            .find(|r| r.group == "accel" && r.name == name && r.key == key)
            .unwrap_or_else(|| panic!("{name} {key}"))
    };
    assert_eq!((row("scale_factor", "z").value, row("scale_factor", "z").sigma), (Some(280.0), Some(0.6)));
    assert_eq!(row("scale_factor", "z").unit, "ppm");
    assert_eq!((row("misalignment", "zy").value, row("misalignment", "zy").unit.as_str()), (Some(58.0), "arcsec"));
    assert_eq!(row("lever_arm", "y_x").value, Some(0.012 + 5e-4));
    assert_eq!((row("lever_arm", "y_x").sigma, row("lever_arm", "y_x").unit.as_str()), (Some(1e-4), "m"));
    assert_eq!((row("time_delay", "tau").value, row("time_delay", "tau").sigma), (Some(2.0e-4), Some(1.4e-5)));
    assert_eq!(row("time_delay", "tau").unit, "s");
    // Unobservable: no value, the sigma still says what the path gave.
    assert_eq!((row("lever_arm", "z_z").value, row("lever_arm", "z_z").sigma), (None, Some(1e-4)));
    assert!(csv.contains("accel,lever_arm,z_z,,0.0001,m\n"), "{csv}");

    let (ok, out, err) = station(dir.path(), &["results", "history", "SN0003", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let cals = v["calibrations"].as_array().unwrap();
    assert_eq!(cals.len(), 2);
    let param = |cal: &serde_json::Value, id: &str| {
        cal["parameters"].as_array().unwrap().iter().find(|p| p["id"] == id).cloned().unwrap_or_else(|| panic!("{id}"))
    };
    for id in ["accel.scale_factor.x", "accel.misalignment.yx", "accel.lever_arm.y_x", "accel.time_delay.tau"] {
        let p = param(&cals[0], id);
        assert!(p["value"].is_f64() && p["sigma"].as_f64().unwrap() > 0.0, "{id}: {p}");
    }
    assert!(param(&cals[1], "accel.lever_arm.z_z")["value"].is_null());
    let moves = v["moves"].as_array().unwrap();
    let ids: Vec<&str> = moves.iter().map(|m| m["parameter"].as_str().unwrap()).collect();
    assert_eq!(ids, ["accel.lever_arm.y_x"], "only the moved arm is flagged");
    assert_eq!((moves[0]["from_run"].as_str(), moves[0]["unit"].as_str()), (Some(&*first.to_string()), Some("m")));
    let (ok, table, err) = station(dir.path(), &["results", "history", "SN0003"]);
    assert!(ok, "{err}");
    let block = table.split("\n\n").find(|b| b.starts_with("rz_z (accel.lever_arm.z_z, m)")).expect(&table);
    assert!(block.contains("unobservable"), "{block}");
    for head in
        ["dka_x (accel.scale_factor.x, ppm)", "Ma_zy (accel.misalignment.zy, arcsec)", "tau (accel.time_delay.tau, s)"]
    {
        assert!(table.contains(head), "missing {head} in:\n{table}");
    }

    // The first (all observable) as station.comp/2; the second has a hole.
    let (ok, comp, err) =
        station(dir.path(), &["results", "export", &first.to_string(), "--format", "comp", "--force"]);
    assert!(ok, "{err}");
    let c = Compensation::parse(&comp).unwrap();
    assert_eq!(c.accel_extended.as_ref().map(|x| x.time_delay_s), Some(2.0e-4));
    let (ok, _, err) = station(dir.path(), &["results", "export", &second.to_string(), "--format", "comp", "--force"]);
    assert!(!ok && err.contains("rz_z") && err.contains("unobservable"), "{err}");
}

/// `station run --operator NAME` stores the name with the run: the store's
/// row has it, `results list` and `results show` print it, and the
/// certificate from the store carries it (a --operator given to `station
/// report` does not replace it).
#[test]
fn the_operator_stored_with_a_run_is_listed_shown_and_certified() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("station.toml"), "[store]\ndatabase = \"runs.db\"\n").unwrap();
    let store = Store::open_for_station(&dir.path().join("runs.db"), "lab-7").unwrap();
    let r = report_support::synthetic_run(1);
    let mut ids = Vec::new();
    for operator in [Some("A. Smith"), None] {
        let id = store
            .begin(&NewRun {
                model: "RLG-IMU".into(),
                serial_number: r.imu.serial_number.clone(),
                stage: "gyro".into(),
                mode: "table".into(),
                config_toml: String::new(),
                config_digest: "feedbeef".into(),
                capture_path: None,
                operator: operator.map(str::to_string),
            })
            .unwrap();
        store.finish(id, &RunStatus::Completed, Some(&r.to_json_pretty()), None).unwrap();
        ids.push(id);
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    drop(store);

    let (ok, out, err) = station(dir.path(), &["results", "list"]);
    assert!(ok, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert!(lines[0].contains("station") && lines[0].contains("operator"), "{out}");
    let row = |id: i64| lines.iter().find(|l| l.trim_start().starts_with(&format!("{id} "))).copied().unwrap();
    assert!(row(ids[0]).contains("lab-7") && row(ids[0]).contains("A. Smith"), "{out}");
    assert!(!row(ids[1]).contains("A. Smith"), "{out}");
    let (ok, out, _) = station(dir.path(), &["results", "list", "--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v[1]["operator"], "A. Smith", "{v}");
    assert!(v[0]["operator"].is_null(), "{v}");
    let (ok, out, _) = station(dir.path(), &["results", "show", &ids[0].to_string()]);
    assert!(ok && out.contains("operator A. Smith"), "{out}");
    let (ok, out, _) = station(dir.path(), &["results", "show", &ids[1].to_string()]);
    assert!(ok && out.contains("operator not recorded"), "{out}");

    let (code, _, err) =
        station_code(dir.path(), &["report", &ids[0].to_string(), "--out", "rep", "--operator", "Someone Else"]);
    assert_eq!(code, Some(0), "{err}");
    let html = std::fs::read_to_string(dir.path().join("rep/report.html")).unwrap();
    assert!(html.contains("<td>Operator</td><td>A. Smith</td>"), "from the store");
    assert!(html.contains("<td>Station</td><td>lab-7</td>"));
    assert_eq!(html.matches("<td>Operator</td>").count(), 1);
    assert!(!html.contains("Someone Else") && err.contains("the run recorded operator"), "{err}");
    let md = std::fs::read_to_string(dir.path().join("rep/report.md")).unwrap();
    assert!(md.contains("| Operator | A. Smith |"), "{md}");
}
