//! Every export read back: json, csv, and the compensation file, whose
//! matrices applied to raw output generated with the ICD error model
//! remove the injected errors to within the reported sigmas.

mod report_support;

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use station::export::{export, parse_csv, Compensation, Format, COMP_FORMAT, COMP_FORMAT_2};
use station::report::params::parameters;
use station::result::{
    AccelExtended, AccelStage1Result, CalibrationResult, LeverArms, LowerMisalignment, Misalignment,
};

use report_support::{estimate_of, paper_truth, synthetic_run, FINAL_SIGMAS};

const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;
const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

#[test]
fn json_export_reads_back_identically() {
    let r = synthetic_run(3);
    let text = export(&r, Format::Json).unwrap();
    let back: CalibrationResult = serde_json::from_str(&text).unwrap();
    let (a, b) = (parameters(&back), parameters(&r));
    assert_eq!(a.len(), b.len());
    for (a, b) in a.iter().zip(&b) {
        assert_eq!((a.value.to_bits(), a.sigma.to_bits()), (b.value.to_bits(), b.sigma.to_bits()), "{}", a.id());
    }
    assert_eq!(back.run.keys().collect::<Vec<_>>(), r.run.keys().collect::<Vec<_>>());
    let again = export(&back, Format::Json).unwrap();
    if again != text {
        let n = again.lines().zip(text.lines()).position(|(x, y)| x != y);
        panic!("second export differs at line {n:?}");
    }
}

#[test]
fn json_unobservable_null_reads_back_as_nan() {
    let mut r = paper_truth();
    r.gyro.as_mut().unwrap().scale_factor_ppm[0] = f64::NAN;
    let text = export(&r, Format::Json).unwrap();
    assert!(text.contains("null"), "{text}");
    let back: CalibrationResult = serde_json::from_str(&text).unwrap();
    assert!(back.gyro.unwrap().scale_factor_ppm[0].is_nan());
    // No compensation file from a result with a hole in it; the CSV leaves the field empty.
    let err = export(&r, Format::Comp).unwrap_err().to_string();
    assert!(err.contains("dk_x") && err.contains("unobservable"), "{err}");
    let rows = parse_csv(&export(&r, Format::Csv).unwrap()).unwrap();
    assert_eq!(rows[3].value, None);
    assert_eq!(rows[3].key, "x");
}

#[test]
fn csv_has_one_row_per_parameter_with_exact_values() {
    let mut r = synthetic_run(4);
    r.accel_stage1 = Some(AccelStage1Result {
        bias_m_s2: [1e-4, -2e-4, 3e-4],
        bias_sigma_m_s2: [1e-6; 3],
        scale_factor_ppm: [10.0, 20.0, 30.0],
        scale_factor_sigma_ppm: [0.5; 3],
        misalignment_arcsec: Misalignment::from_array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        misalignment_sigma_arcsec: Misalignment::from_array([0.1; 6]),
    });
    let text = export(&r, Format::Csv).unwrap();
    let rows = parse_csv(&text).unwrap();
    let params = parameters(&r);
    // 15 stage-2 parameters (the 21 states less velocity and attitude) + 12 stage-1.
    assert_eq!(rows.len(), 15 + 12);
    assert_eq!(rows.len(), params.len());
    for (row, p) in rows.iter().zip(&params) {
        assert_eq!(row.group, p.group.key());
        assert_eq!(row.name, p.kind.key());
        assert_eq!(row.key, p.key);
        assert_eq!(row.value.unwrap().to_bits(), p.value.to_bits(), "{}", p.id());
        assert_eq!(row.sigma.unwrap().to_bits(), p.sigma.to_bits(), "{}", p.id());
        assert_eq!(row.unit, p.unit);
    }
    assert!(rows.iter().any(|r| r.group == "gyro" && r.name == "misalignment" && r.key == "zy" && r.unit == "arcsec"));
    assert!(parse_csv("group,name\n").is_err());
}

#[test]
fn comp_file_reads_back_and_documents_its_convention() {
    let r = synthetic_run(5);
    let text = export(&r, Format::Comp).unwrap();
    for needle in ["format station.comp/1", "corrected = C * (measured - b)", "rad/s", "m/s^2", "w_meas = w + eps"] {
        assert!(text.contains(needle), "missing '{needle}' in:\n{text}");
    }
    let c = Compensation::parse(&text).unwrap();
    let direct = Compensation::from_result(&r).unwrap();
    assert_eq!(c, direct, "the text carries the matrices exactly");
    assert_eq!(c.serial_number, "SN0001");
    // Malformed files are refused with the line.
    let bad = text.replace("gyro.matrix_row_y", "gyro.matrix_row_q");
    assert!(Compensation::parse(&bad).unwrap_err().to_string().contains("line"));
    let missing: String =
        text.lines().filter(|l| !l.starts_with("accel.bias_m_s2")).map(|l| format!("{l}\n")).collect();
    assert!(Compensation::parse(&missing).unwrap_err().to_string().contains("accel: no bias"));
}

/// The unit's raw output by the ICD model: w_meas = w + eps + (dK + M) w.
fn raw_gyro(truth: &CalibrationResult, w: &Vector3<f64>) -> Vector3<f64> {
    let g = truth.gyro.as_ref().unwrap();
    let eps = Vector3::from(g.bias_deg_h) * DEG_H;
    let k = Matrix3::from_diagonal(&(Vector3::from(g.scale_factor_ppm) * 1e-6))
        + g.misalignment_arcsec.to_matrix() * ARCSEC;
    w + eps + k * w
}

#[test]
fn comp_file_removes_injected_errors_to_within_the_sigmas() {
    let truth = paper_truth();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // The calibration's estimate: within 1 sigma of the truth.
    let est = estimate_of(&truth, FINAL_SIGMAS, 1.0, &mut rng);
    let comp = Compensation::parse(&export(&est, Format::Comp).unwrap()).unwrap();
    let (gyro, accel) = (comp.gyro.unwrap(), comp.accel.unwrap());
    let s = FINAL_SIGMAS;
    let mut worst_ratio: f64 = 0.0;
    let (mut raw_ss, mut corr_ss) = (0.0, 0.0);
    for _ in 0..2000 {
        // Rates up to the table's 50 deg/s on any axis.
        let w = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 100.0_f64.to_radians());
        let corrected = gyro.apply(&raw_gyro(&truth, &w));
        let uncorrected_err = raw_gyro(&truth, &w) - w;
        for i in 0..3 {
            // 1-sigma of the corrected rate: bias, scale factor and the two
            // misalignments of row i, each times its rate.
            let mut var = (s[0] * DEG_H).powi(2) + (s[1] * 1e-6 * w[i]).powi(2);
            for j in 0..3 {
                if j != i {
                    var += (s[2] * ARCSEC * w[j]).powi(2);
                }
            }
            let err = (corrected[i] - w[i]).abs();
            worst_ratio = worst_ratio.max(err / var.sqrt());
            assert!(err <= 3.0 * var.sqrt(), "axis {i}: residual {err:e} rad/s vs 1-sigma {:e}", var.sqrt());
            raw_ss += uncorrected_err[i].powi(2);
            corr_ss += (corrected[i] - w[i]).powi(2);
        }
    }
    // The raw error was far larger: the compensation removed it.
    assert!(raw_ss > 1e4 * corr_ss, "raw {raw_ss:e} vs corrected {corr_ss:e}");
    assert!(worst_ratio > 0.1, "the estimate was off by up to a sigma; residuals cannot all vanish");
    // Accelerometer: f_meas = f + nabla (stage 2 only).
    let nabla = Vector3::from(truth.accel.as_ref().unwrap().bias_m_s2);
    for _ in 0..100 {
        let f = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 20.0);
        let err = accel.apply(&(f + nabla)) - f;
        assert!(err.amax() <= 3.0 * s[3], "{err:?}");
    }
    // Increments: the same over dt.
    let w = Vector3::new(0.3, -0.2, 0.5);
    let dt = 0.005;
    let inc = gyro.apply_increment(&(raw_gyro(&truth, &w) * dt), dt);
    assert!((inc / dt - gyro.apply(&raw_gyro(&truth, &w))).amax() < 1e-12);
}

#[test]
fn comp_file_combines_stage1_and_stage2_accelerometer() {
    let mut truth = paper_truth();
    let s1 = AccelStage1Result {
        bias_m_s2: [2e-4, -1e-4, 3e-4],
        bias_sigma_m_s2: [2e-6; 3],
        scale_factor_ppm: [150.0, -80.0, 60.0],
        scale_factor_sigma_ppm: [1.0; 3],
        misalignment_arcsec: Misalignment::from_array([20.0, -15.0, 30.0, 5.0, -40.0, 10.0]),
        misalignment_sigma_arcsec: Misalignment::from_array([0.5; 6]),
    };
    truth.accel_stage1 = Some(s1.clone());
    let comp = Compensation::parse(&export(&truth, Format::Comp).unwrap()).unwrap();
    let accel = comp.accel.unwrap();
    let k1 = Matrix3::from_diagonal(&(Vector3::from(s1.scale_factor_ppm) * 1e-6))
        + s1.misalignment_arcsec.to_matrix() * ARCSEC;
    let nabla = Vector3::from(truth.accel.as_ref().unwrap().bias_m_s2);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..100 {
        let f = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 20.0);
        // Stage-1 model, then the stage-2 bias on the stage-1 corrected output:
        // f_s1 = (I + K1)^-1 (f_meas - b1) = f + nabla.
        let f_meas = Vector3::from(s1.bias_m_s2) + (Matrix3::identity() + k1) * (f + nabla);
        let err = accel.apply(&f_meas) - f;
        assert!(err.amax() < 1e-12, "{err:?}");
    }
}

/// `station results export --format comp` refuses a result that fails its
/// spec or has degraded steps, says why, and writes it only with --force,
/// marked in its header.
#[test]
fn comp_export_refuses_a_failing_or_degraded_result_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let export = |r: &CalibrationResult, force: bool| {
        let file = dir.path().join("result.json");
        std::fs::write(&file, serde_json::to_string(r).unwrap()).unwrap();
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_station"));
        cmd.current_dir(dir.path()).args(["results", "export"]).arg(&file).args(["--format", "comp"]);
        if force {
            cmd.arg("--force");
        }
        cmd.output().unwrap()
    };
    let good = estimate_of(&paper_truth(), FINAL_SIGMAS, 0.0, &mut ChaCha8Rng::seed_from_u64(1));
    let o = export(&good, false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!String::from_utf8_lossy(&o.stdout).contains("--force"));

    let mut failing = good.clone();
    failing.gyro.as_mut().unwrap().bias_sigma_deg_h[1] = 0.5;
    let mut degraded = good.clone();
    degraded.run.insert("degraded_steps".into(), serde_json::json!([2]));
    for (r, why) in [(&failing, "fails its spec"), (&degraded, "steps 2 are degraded")] {
        let o = export(r, false);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && o.stdout.is_empty(), "{err}");
        assert!(err.contains(why) && err.contains("--force"), "{err}");
        let o = export(r, true);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.starts_with("# WRITTEN WITH --force") && text.contains(why), "{text}");
        Compensation::parse(&text).expect("the forced file still parses");
    }
}

/// An extended-model result (filter.model = "extended"): the paper's unit
/// plus accelerometer scale factor, lower-triangular misalignment, size
/// effect and delay, each with a sigma.
fn extended_result() -> CalibrationResult {
    let mut r = paper_truth();
    r.accel.as_mut().unwrap().extended = Some(AccelExtended {
        scale_factor_ppm: [150.0, -220.0, 280.0],
        scale_factor_sigma_ppm: [0.6, 0.61, 0.51],
        misalignment_arcsec: LowerMisalignment { yx: 31.0, zx: -45.0, zy: 58.0 },
        misalignment_sigma_arcsec: LowerMisalignment { yx: 0.56, zx: 0.53, zy: 0.73 },
        lever_arms_m: LeverArms { y: [0.012, 0.004, -0.003], z: [-0.006, 0.015, 0.011] },
        lever_arms_sigma_m: LeverArms { y: [8.6e-5, 8.6e-5, 1.3e-4], z: [8.8e-5, 1.27e-4, 8.8e-5] },
        time_delay_s: 2.0e-4,
        time_delay_sigma_s: 1.4e-5,
    });
    r.run.insert("filter_model".into(), serde_json::json!("extended"));
    r
}

/// `A2 = I + dKa + Ma` (Ma lower triangular) of an extended result.
fn accel_a2(r: &CalibrationResult) -> Matrix3<f64> {
    let x = r.accel.as_ref().unwrap().extended.as_ref().unwrap();
    let m = x.misalignment_arcsec;
    Matrix3::identity()
        + Matrix3::from_diagonal(&(Vector3::from(x.scale_factor_ppm) * 1e-6))
        + Matrix3::new(0.0, 0.0, 0.0, m.yx, 0.0, 0.0, m.zx, m.zy, 0.0) * ARCSEC
}

#[test]
fn comp2_carries_an_extended_result_and_reads_back_values_and_sigmas() {
    let r = extended_result();
    let text = export(&r, Format::Comp).unwrap();
    for needle in [
        "format station.comp/2",
        "A = [w' x] + [w x]^2",
        "e_y = (A r_y)_y + tau (w x f_c)_y",
        "f_meas(t) = f(t - tau)",
        "C_accel = (A1 A2)^-1",
    ] {
        assert!(text.contains(needle), "missing '{needle}' in:\n{text}");
    }
    let c = Compensation::parse(&text).unwrap();
    assert_eq!(c, Compensation::from_result(&r).unwrap(), "the text carries everything exactly");
    assert_eq!(c.format(), COMP_FORMAT_2);
    // Values and sigmas back, bit for bit (shortest round-trip numbers).
    let x = r.accel.as_ref().unwrap().extended.as_ref().unwrap();
    let t = c.accel_extended.as_ref().expect("the extended terms");
    assert_eq!(t.lever_arm_y_m, Vector3::from(x.lever_arms_m.y));
    assert_eq!(t.lever_arm_z_m, Vector3::from(x.lever_arms_m.z));
    assert_eq!(t.lever_arm_y_sigma_m, Vector3::from(x.lever_arms_sigma_m.y));
    assert_eq!(t.lever_arm_z_sigma_m, Vector3::from(x.lever_arms_sigma_m.z));
    assert_eq!((t.time_delay_s, t.time_delay_sigma_s), (x.time_delay_s, x.time_delay_sigma_s));
    assert_eq!(t.scale_factor_sigma, Vector3::from(x.scale_factor_sigma_ppm) * 1e-6);
    assert_eq!(t.misalignment_sigma_rad, Vector3::from(x.misalignment_sigma_arcsec.to_array()) * ARCSEC);
    // The accelerometer matrix undoes f_meas = A2 (f + nabla): scale factor
    // and misalignment come back out of C^-1 to 1e-12 of their ppm/arcsec.
    let accel = c.accel.as_ref().unwrap();
    let k = accel.matrix.try_inverse().unwrap() - Matrix3::identity();
    for i in 0..3 {
        assert!((k[(i, i)] / 1e-6 - x.scale_factor_ppm[i]).abs() < 1e-9, "sf {i}: {}", k[(i, i)] / 1e-6);
    }
    for (v, (row, col)) in x.misalignment_arcsec.to_array().iter().zip([(1, 0), (2, 0), (2, 1)]) {
        assert!((k[(row, col)] / ARCSEC - v).abs() < 1e-9, "Ma {row}{col}");
        assert!(k[(col, row)].abs() < 1e-15, "the upper triangle is zero: the accelerometers define the frame");
    }
    let nabla = Vector3::from(r.accel.as_ref().unwrap().bias_m_s2);
    let a2 = accel_a2(&r);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..100 {
        let f = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 20.0);
        let err = accel.apply(&(a2 * (f + nabla))) - f;
        assert!(err.amax() < 1e-12, "{err:?}");
    }
    // The gyro block is /1's exactly.
    let mut p21 = r.clone();
    p21.accel.as_mut().unwrap().extended = None;
    let c1 = Compensation::parse(&export(&p21, Format::Comp).unwrap()).unwrap();
    assert_eq!((c1.format(), &c1.gyro, c1.accel_extended.is_none()), (COMP_FORMAT, &c.gyro, true));
    assert!(export(&p21, Format::Comp).unwrap().contains("format station.comp/1\n"));
}

#[test]
fn comp2_refuses_a_file_that_mixes_the_formats_or_lacks_a_key() {
    let text = export(&extended_result(), Format::Comp).unwrap();
    // A /1 reader would ignore the size effect and the delay: a /1 file with them is refused.
    let as_v1 = text.replace(&format!("format {COMP_FORMAT_2}"), &format!("format {COMP_FORMAT}"));
    let e = Compensation::parse(&as_v1).unwrap_err().to_string();
    assert!(e.contains("line") && e.contains(COMP_FORMAT_2) && e.contains("remove them"), "{e}");
    for key in ["accel.time_delay_s", "accel.lever_arm_z_sigma_m", "accel.scale_factor_sigma"] {
        let without: String =
            text.lines().filter(|l| l.split_whitespace().next() != Some(key)).map(|l| format!("{l}\n")).collect();
        let e = Compensation::parse(&without).unwrap_err().to_string();
        assert!(e.contains(&format!("no {key} line")), "{key}: {e}");
    }
    let bad = text.replace("accel.time_delay_s 2e-4", "accel.time_delay_s 2e-4 1");
    assert!(Compensation::parse(&bad).unwrap_err().to_string().contains("2 numbers, expected 1"));
    let bad = text.replace("accel.lever_arm_y_m 1.2e-2", "accel.lever_arm_y_m x");
    assert!(Compensation::parse(&bad).unwrap_err().to_string().contains("'x' is not a number"));
    let e = Compensation::parse(&text.replace("station.comp/2", "station.comp/3")).unwrap_err().to_string();
    assert!(e.contains("station.comp/1 or station.comp/2"), "{e}");
}

#[test]
fn comp2_combines_stage1_and_the_extended_stage2() {
    let mut r = extended_result();
    let s1 = AccelStage1Result {
        bias_m_s2: [2e-4, -1e-4, 3e-4],
        bias_sigma_m_s2: [2e-6; 3],
        scale_factor_ppm: [150.0, -80.0, 60.0],
        scale_factor_sigma_ppm: [1.0; 3],
        misalignment_arcsec: Misalignment::from_array([20.0, -15.0, 30.0, 5.0, -40.0, 10.0]),
        misalignment_sigma_arcsec: Misalignment::from_array([0.5; 6]),
    };
    r.accel_stage1 = Some(s1.clone());
    let comp = Compensation::parse(&export(&r, Format::Comp).unwrap()).unwrap();
    let accel = comp.accel.unwrap();
    let a1 = Matrix3::identity()
        + Matrix3::from_diagonal(&(Vector3::from(s1.scale_factor_ppm) * 1e-6))
        + s1.misalignment_arcsec.to_matrix() * ARCSEC;
    let a2 = accel_a2(&r);
    let nabla = Vector3::from(r.accel.as_ref().unwrap().bias_m_s2);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..100 {
        let f = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 20.0);
        // Stage 1 (the front-end) first, then stage 2 extended on its output.
        let f_meas = Vector3::from(s1.bias_m_s2) + a1 * (a2 * (f + nabla));
        let err = accel.apply(&f_meas) - f;
        assert!(err.amax() < 1e-12, "{err:?}");
    }
}

/// A stage-2 result computed on a stage-1 record it does not carry (the
/// station marks `run.stage1_applied`): its file says to load the stage-1
/// record's file first, and the two applied in sequence are exact.
#[test]
fn comp_of_a_result_on_stage1_output_says_to_load_the_stage1_file_first() {
    let s1 = AccelStage1Result {
        bias_m_s2: [2e-4, -1e-4, 3e-4],
        bias_sigma_m_s2: [2e-6; 3],
        scale_factor_ppm: [150.0, -80.0, 60.0],
        scale_factor_sigma_ppm: [1.0; 3],
        misalignment_arcsec: Misalignment::from_array([20.0, -15.0, 30.0, 5.0, -40.0, 10.0]),
        misalignment_sigma_arcsec: Misalignment::from_array([0.5; 6]),
    };
    let mut stage1 = CalibrationResult::new(paper_truth().imu.clone());
    stage1.accel_stage1 = Some(s1.clone());
    let c1 = Compensation::parse(&export(&stage1, Format::Comp).unwrap()).unwrap().accel.unwrap();
    let mut r = extended_result();
    r.run.insert("stage1_applied".into(), serde_json::json!({"id": "r1", "date": "2026-12-15T00:00:00Z"}));
    let text = export(&r, Format::Comp).unwrap();
    assert!(text.contains("NOTE: this result was computed on stage-1 corrected"), "{text}");
    assert!(!export(&extended_result(), Format::Comp).unwrap().contains("NOTE:"));
    let c2 = Compensation::parse(&text).unwrap().accel.unwrap();
    let a1 = Matrix3::identity()
        + Matrix3::from_diagonal(&(Vector3::from(s1.scale_factor_ppm) * 1e-6))
        + s1.misalignment_arcsec.to_matrix() * ARCSEC;
    let (a2, nabla) = (accel_a2(&r), Vector3::from(r.accel.as_ref().unwrap().bias_m_s2));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..100 {
        let f = Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 20.0);
        let f_meas = Vector3::from(s1.bias_m_s2) + a1 * (a2 * (f + nabla));
        let err = c2.apply(&c1.apply(&f_meas)) - f;
        assert!(err.amax() < 1e-12, "{err:?}");
    }
}
