//! Stage 1 on synthetic samples (no simulator): a rigid unit with known
//! accelerometer errors moved through the configured positions.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use station::config::Config;
use station::drivers::imu::{status, Sample};
use station::result::Misalignment;
use station::stage1::{self, Stage1Error, Stage1Position};

const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

struct Truth {
    bias: Vector3<f64>,
    a: Matrix3<f64>,
    sf_ppm: [f64; 3],
    mis: Misalignment,
}

fn truth() -> Truth {
    let bias = Vector3::new(4.9e-4, -3.4e-4, 5.9e-4);
    let sf_ppm = [60.0, -35.0, 80.0];
    let mis = Misalignment { xy: 15.0, xz: -22.0, yx: 31.0, yz: -12.0, zx: 18.0, zy: -36.0 };
    let a = Matrix3::identity()
        + Matrix3::from_diagonal(&Vector3::from(sf_ppm).scale(1e-6))
        + mis.to_matrix().scale(ARCSEC);
    Truth { bias, a, sf_ppm, mis }
}

/// Samples and recorded positions. `disturb(i, t_in_dwell)` adds a
/// specific force at position i. Table error: a random rotation per position.
struct Run {
    samples: Vec<Sample>,
    positions: Vec<Stage1Position>,
}

fn synth(
    cfg: &Config,
    seed: u64,
    table_err_arcsec: f64,
    attitudes: &[Matrix3<f64>],
    disturb: &dyn Fn(usize, f64) -> Vector3<f64>,
) -> Run {
    let t = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = stage1::site_gravity_m_s2(&cfg.site);
    let fs = cfg.imu.sample_rate_hz;
    let dt = 1.0 / fs;
    let vrw = cfg.imu.vrw_ug_rthz * 1e-6 * 9.80665 * dt.sqrt();
    let (move_s, dwell_s) = (6.0, cfg.stage1.dwell_s);
    let mut samples = Vec::new();
    let mut positions = Vec::new();
    let mut vel = [0.5f64; 3];
    let mut vel_out = [0i64; 3];
    let mut emit = |c_true: &Matrix3<f64>, extra: Vector3<f64>, samples: &mut Vec<Sample>, rng: &mut ChaCha8Rng| {
        let f_true = c_true.transpose() * Vector3::new(0.0, 0.0, g) + extra;
        let f_meas = t.bias + t.a * f_true;
        let mut counts = [0i32; 3];
        for i in 0..3 {
            vel[i] += (f_meas[i] * dt + vrw * gauss(rng)) / cfg.imu.accel_pulse_m_s[i];
            let c = vel[i].floor() as i64;
            counts[i] = (c - vel_out[i]) as i32;
            vel_out[i] = c;
        }
        let k = samples.len() as u64 + 1;
        samples.push(Sample {
            seq: (k & 0xFFFF) as u16,
            t_us: (k as f64 * 1e6 / fs).round() as u32,
            gyro_counts: [0; 3],
            accel_counts: counts,
            temp_centi_c: 2500,
            status: status::ACCELS_VALID,
        });
    };
    let mut prev = UnitQuaternion::identity();
    for (i, c_rep) in attitudes.iter().enumerate() {
        // The table's true attitude: the reported one with a small error.
        let err = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * table_err_arcsec * ARCSEC;
        let c_true = Rotation3::new(err).into_inner() * c_rep;
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_true));
        let n_move = if i == 0 { (2.0 * fs) as usize } else { (move_s * fs) as usize };
        for m in 0..n_move {
            let s = (m as f64 + 1.0) / n_move as f64;
            let c = prev.try_slerp(&q, s, 1e-12).unwrap_or(q).to_rotation_matrix().into_inner();
            emit(&c, Vector3::zeros(), &mut samples, &mut rng);
        }
        let t_start = samples.len() as f64 / fs;
        for m in 0..(dwell_s * fs) as usize {
            let extra = disturb(i, m as f64 / fs);
            emit(&c_true, extra, &mut samples, &mut rng);
        }
        let t_end = samples.len() as f64 / fs;
        let r = c_rep;
        positions.push(Stage1Position {
            label: format!("P{:02}", i + 1),
            t_start_s: t_start,
            t_end_s: t_end,
            c_b_n: [0, 1, 2].map(|row| [0, 1, 2].map(|col| r[(row, col)])),
            inner_deg: None,
            outer_deg: None,
        });
        prev = q;
    }
    Run { samples, positions }
}

fn cfg() -> Config {
    let mut c = Config::default();
    c.stage1.dwell_s = 30.0;
    c
}

fn attitudes(c: &Config) -> Vec<Matrix3<f64>> {
    stage1::nominal_attitudes(&c.stage1, &c.table)
}

#[test]
fn default_positions_put_every_axis_up_and_down() {
    let c = Config::default();
    let ups: Vec<Vector3<f64>> = attitudes(&c).iter().map(|m| m.row(2).transpose()).collect();
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let n = ups.iter().filter(|u| (u[axis] * sign - 1.0).abs() < 1e-9).count();
            assert!(n >= 3, "axis {axis} sign {sign}: {n} positions");
        }
    }
    assert_eq!(ups.len(), 24);
    // The path is valid on the default two-axis table.
    assert!(c.stage1.check_path(&c.table).is_empty(), "{:?}", c.stage1.check_path(&c.table));
}

#[test]
fn recovers_the_twelve_parameters_within_their_sigmas() {
    let c = cfg();
    let t = truth();
    let run = synth(&c, 1, 2.0, &attitudes(&c), &|_, _| Vector3::zeros());
    let out = stage1::run_replay(&c, run.samples, run.positions).expect("stage 1");
    let r = &out.result;
    assert_eq!(out.used, 24);
    assert_eq!(out.gyro_valid_samples, 0, "gyros off");
    for j in 0..3 {
        let e = r.bias_m_s2[j] - t.bias[j];
        assert!(
            e.abs() < 2e-5 && e.abs() < 3.0 * r.bias_sigma_m_s2[j],
            "bias {j}: err {e:e} sigma {:e}",
            r.bias_sigma_m_s2[j]
        );
        let e = r.scale_factor_ppm[j] - t.sf_ppm[j];
        assert!(
            e.abs() < 5.0 && e.abs() < 3.0 * r.scale_factor_sigma_ppm[j],
            "sf {j}: err {e} sigma {}",
            r.scale_factor_sigma_ppm[j]
        );
    }
    let (est, sig, tru) = (r.misalignment_arcsec.to_array(), r.misalignment_sigma_arcsec.to_array(), t.mis.to_array());
    for k in 0..6 {
        let e = est[k] - tru[k];
        assert!(e.abs() < 3.0 && e.abs() < 3.0 * sig[k], "mis {}: err {e} sigma {}", Misalignment::KEYS[k], sig[k]);
    }
    // Sigmas are real numbers, not zeros.
    assert!(r.bias_sigma_m_s2.iter().all(|s| *s > 1e-7 && *s < 2e-5));
    let res = out.to_result(&c);
    assert_eq!(res.run["stage"], "accel");
    assert_eq!(res.run["positions"].as_array().map(|a| a.len()), Some(24));
}

#[test]
fn a_position_where_the_unit_moved_is_refused_by_name() {
    let c = cfg();
    // Someone leans on the table during position 5: 0.05 m/s^2 for 3 s.
    let bump = |i: usize, t: f64| {
        if i == 4 && (10.0..13.0).contains(&t) {
            Vector3::new(0.05, 0.0, 0.0)
        } else {
            Vector3::zeros()
        }
    };
    let run = synth(&c, 2, 2.0, &attitudes(&c), &bump);
    let err = stage1::run_replay(&c, run.samples, run.positions).expect_err("must refuse");
    let msg = err.to_string();
    assert!(matches!(err, Stage1Error::BadPositions(ref v) if v.len() == 1 && v[0].0 == "P05"), "{msg}");
    assert!(msg.contains("P05") && msg.contains("re-measure"), "{msg}");
}

#[test]
fn a_slipped_unit_is_refused_and_a_remeasured_position_is_accepted() {
    let c = cfg();
    let mut att = attitudes(&c);
    // The unit shifted by 0.1 deg in its fixture halfway through position 9
    // (a specific-force step far below the stillness threshold): its dwell
    // scatters far more than the accelerometer noise.
    let slip = |i: usize, t: f64| if i == 8 && t > 15.0 { Vector3::new(0.0, 0.0171, 0.0) } else { Vector3::zeros() };
    let run = synth(&c, 3, 2.0, &att, &slip);
    let err = stage1::run_replay(&c, run.samples, run.positions).expect_err("must refuse");
    assert!(err.to_string().contains("P09"), "{err}");
    // The executor re-measures it: the same pose again at the end.
    att.push(att[8]);
    let run = synth(&c, 3, 2.0, &att, &slip);
    let out = stage1::run_replay(&c, run.samples, run.positions).expect("re-measured");
    assert!(!out.positions[8].used && out.positions[24].used);
    assert!(out.positions[8].reason.is_some());
}

#[test]
fn a_wrong_reported_attitude_is_an_outlier() {
    let c = cfg();
    let att = attitudes(&c);
    let mut run = synth(&c, 4, 2.0, &att, &|_, _| Vector3::zeros());
    // A table fault: position 14 reports an attitude 0.05 deg off the truth.
    let bad = Rotation3::new(Vector3::new(0.05f64.to_radians(), 0.0, 0.0)).into_inner() * att[13];
    run.positions[13].c_b_n = [0, 1, 2].map(|r| [0, 1, 2].map(|k| bad[(r, k)]));
    let err = stage1::run_replay(&c, run.samples, run.positions).expect_err("must refuse");
    let msg = err.to_string();
    assert!(msg.contains("P14") && msg.contains("outlier"), "{msg}");
}

#[test]
fn too_few_positions_are_refused_with_the_reason() {
    let mut c = cfg();
    // Only the table's own mount: the up direction never leaves one great
    // circle, so x and y cannot be told apart.
    c.stage1.positions.truncate(12);
    let run = synth(&c, 5, 2.0, &attitudes(&c), &|_, _| Vector3::zeros());
    let err = stage1::run_replay(&c, run.samples, run.positions).expect_err("unobservable");
    assert!(err.to_string().contains("do not determine"), "{err}");
}

#[test]
fn the_mount_convention_matches_the_conventions_page() {
    // Table's own mount at zero: inner axis body (x+y)/sqrt2 points North, z Up.
    let c = Config::default();
    let c0 = stage1::mount_c0(&c.table, None);
    let n = c0 * Vector3::new(1.0, 1.0, 0.0).normalize();
    assert!((n - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    assert!((c0 * Vector3::z() - Vector3::z()).norm() < 1e-12);
    // Inner +90 deg (right-handed about North) tips Up toward East... and
    // the body z then points East: Rot(N, 90) maps Up to East.
    let c = stage1::table_attitude(&c0, 90.0, 0.0);
    assert!((c * Vector3::z() - Vector3::x()).norm() < 1e-12);
    // Outer +90 (counter-clockwise from above) turns North to West.
    let c = stage1::table_attitude(&c0, 0.0, 90.0);
    assert!((c * Vector3::new(1.0, 1.0, 0.0).normalize() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
}
