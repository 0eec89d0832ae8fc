#![allow(clippy::field_reassign_with_default, clippy::needless_range_loop)]
//! The simulator's physics against closed forms (issue 3, "Done when").

use nalgebra::{Matrix3, Vector3};
use station_drivers::imu::{status, Sample};
use station_drivers::sim::timeline::TableTimeline;
use station_drivers::sim::world::{log_so3, rot_up, ARCSEC_RAD, DEG_RAD, EARTH_RATE_RAD_S};
use station_drivers::sim::{
    ImuNominal, MisalignmentArcsec, Motion, Pose, SimConfig, SimImu, Site, TableAxis, TableGeometry,
    TableTimelineBuilder,
};

const LAT_DEG: f64 = 28.22;
/// WGS-84 normal gravity at 28.22 deg, 50 m, computed outside this code base.
const G_28_22_50M: f64 = 9.791_726_774_337_148;

fn site() -> Site {
    Site::new(LAT_DEG, 50.0, None)
}

fn earth_rate_n() -> Vector3<f64> {
    let l = LAT_DEG * DEG_RAD;
    Vector3::new(0.0, EARTH_RATE_RAD_S * l.cos(), EARTH_RATE_RAD_S * l.sin())
}

/// A quiet unit: rigid, no noise, no dither, no table error, no errors.
fn ideal() -> SimConfig {
    let mut c = SimConfig::default();
    c.rigid_mount = true;
    c.gyro.bias_deg_h = [0.0; 3];
    c.gyro.scale_factor_ppm = [0.0; 3];
    c.gyro.misalignment_arcsec = MisalignmentArcsec::default();
    c.gyro.arw_deg_rth = 0.0;
    c.accel.turn_on_bias_m_s2 = [0.0; 3];
    c.accel.vrw_ug_rthz = 0.0;
    c.dither.amplitude_arcsec = [0.0; 3];
    c.table.attitude_error_arcsec = 0.0;
    c
}

/// Sums of counts over a run.
struct Sums {
    gyro: [i64; 3],
    accel: [i64; 3],
    last: Sample,
}

fn run<M: Motion>(imu: &mut SimImu, m: &M, n: u64) -> Sums {
    let mut s = Sums { gyro: [0; 3], accel: [0; 3], last: Sample::default() };
    for _ in 0..n {
        let x = imu.step(m);
        for i in 0..3 {
            s.gyro[i] += x.gyro_counts[i] as i64;
            s.accel[i] += x.accel_counts[i] as i64;
        }
        s.last = x;
    }
    s
}

/// Exact measured angle (rad) and velocity (m/s) per channel: counts plus
/// the carried fraction.
fn exact(imu: &SimImu, s: &Sums, nom: &ImuNominal) -> (Vector3<f64>, Vector3<f64>) {
    let (rg, ra) = imu.quantisation_residue();
    let th = Vector3::from_fn(|i, _| (s.gyro[i] as f64 + rg[i]) * nom.gyro_pulse_arcsec[i] * ARCSEC_RAD);
    let dv = Vector3::from_fn(|i, _| (s.accel[i] as f64 + ra[i]) * nom.accel_pulse_m_s[i]);
    (th, dv)
}

/// Body z up, inner axis 45 deg between x and y pointing North (the default table at zero).
fn level_c_b_n() -> Matrix3<f64> {
    let r = std::f64::consts::FRAC_1_SQRT_2;
    // Rows: the body directions of East, North, Up.
    Matrix3::new(r, -r, 0.0, r, r, 0.0, 0.0, 0.0, 1.0)
}

fn gyro_model(c: &SimConfig) -> (Matrix3<f64>, Vector3<f64>) {
    let g = &c.gyro;
    let m = Matrix3::identity()
        + Matrix3::from_diagonal(&Vector3::from(g.scale_factor_ppm).map(|p| p * 1e-6))
        + g.misalignment_arcsec.to_matrix() * ARCSEC_RAD;
    (m, Vector3::from(g.bias_deg_h) * DEG_RAD / 3600.0)
}

#[test]
fn static_unit_sees_gravity_and_earth_rate() {
    let nom = ImuNominal::default();
    let c = level_c_b_n();
    let still = move |_t: f64| Pose::still(c);
    let (dur, n) = (300.0, 600_000);
    assert!((EARTH_RATE_RAD_S / DEG_RAD * 3600.0 - 15.041).abs() < 1e-3);

    // Noise-free, error-free: exact to rounding.
    let cfg = ideal();
    let mut imu = SimImu::new(&cfg, site(), nom);
    let s = run(&mut imu, &still, n);
    let (th, dv) = exact(&imu, &s, &nom);
    let w_b = c.transpose() * earth_rate_n();
    let deg_h = DEG_RAD / 3600.0;
    assert!(((th / dur).norm() / deg_h - 15.041_067).abs() < 1e-5, "{}", (th / dur).norm() / deg_h);
    for i in 0..3 {
        assert!((th[i] / dur - w_b[i]).abs() < 1e-6 * deg_h, "gyro {i}: {} vs {}", th[i] / dur, w_b[i]);
    }
    // North component split between x and y, vertical on z.
    assert!((w_b[0] - w_b[1]).abs() < 1e-18 && (w_b[2] - earth_rate_n()[2]).abs() < 1e-18);
    assert!((dv[2] / dur - G_28_22_50M).abs() < 1e-9, "{}", dv[2] / dur);
    assert!(dv[0].abs() / dur < 1e-9 && dv[1].abs() / dur < 1e-9);
    assert_eq!(s.last.status, status::NOMINAL);

    // With the paper's errors and the default noise: (I + dK + M) w + eps,
    // within 4 sigma of what ARW and VRW allow over the run.
    let mut cfg = SimConfig::default();
    cfg.rigid_mount = true;
    cfg.table.attitude_error_arcsec = 0.0;
    cfg.accel.turn_on_bias_m_s2 = [1e-4, -2e-4, 3e-4];
    let mut imu = SimImu::new(&cfg, site(), nom);
    let s = run(&mut imu, &still, n);
    let (th, dv) = exact(&imu, &s, &nom);
    let (m, eps) = gyro_model(&cfg);
    let want = m * w_b + eps;
    let sigma_rate = cfg.gyro.arw_deg_rth * DEG_RAD / 60.0 / dur.sqrt();
    // Dither: whole periods in 300 s, sums to zero.
    for i in 0..3 {
        let got = th[i] / dur;
        assert!((got - want[i]).abs() < 4.0 * sigma_rate, "gyro {i}: {} vs {} deg/h", got / deg_h, want[i] / deg_h);
    }
    let sigma_f = cfg.accel.vrw_ug_rthz * 1e-6 * 9.80665 / dur.sqrt();
    let f_want = Vector3::new(0.0, 0.0, G_28_22_50M) + Vector3::from(cfg.accel.turn_on_bias_m_s2);
    for i in 0..3 {
        assert!((dv[i] / dur - f_want[i]).abs() < 4.0 * sigma_f, "accel {i}: {}", dv[i] / dur - f_want[i]);
    }
}

fn quiet_table(
    cfg: &SimConfig,
    geometry: TableGeometry,
    build: impl FnOnce(&mut TableTimelineBuilder),
) -> TableTimeline {
    let mut b = TableTimelineBuilder::new(geometry, cfg);
    build(&mut b);
    b.finish().0
}

#[test]
fn constant_rate_turn_integrates_to_360_times_scale_factor_plus_bias() {
    let nom = ImuNominal::default();
    let mut cfg = ideal();
    cfg.gyro = SimConfig::default().gyro;
    cfg.gyro.arw_deg_rth = 0.0;
    cfg.dither = SimConfig::default().dither;
    // z up, inner axis along x: the outer turn is about body z.
    let geometry = TableGeometry { inner_axis_body: [1.0, 0.0, 0.0], ..TableGeometry::default() };
    let c0 = geometry.c0();
    let tl = quiet_table(&cfg, geometry, |b| {
        b.dwell(10.0);
        b.turn(TableAxis::Outer, 360.0, 20.0);
        b.dwell(10.0);
    });
    let dur = tl.duration_s;
    assert!((dur - 39.0).abs() < 1e-9, "{dur}");
    let n = (dur * 2000.0).round() as u64;
    let mut imu = SimImu::new(&cfg, site(), nom);
    let s = run(&mut imu, &tl, n);
    let (th, _) = exact(&imu, &s, &nom);
    let (m, eps) = gyro_model(&cfg);
    // z: (360 deg + vertical Earth rate x T) x (1 + dk_z) + bias x T, up to
    // the cross-axis terms M_zx, M_zy of the horizontal Earth rate (< 1 arcsec).
    let turned = 360.0 * DEG_RAD + earth_rate_n()[2] * dur;
    let simple = turned * (1.0 + cfg.gyro.scale_factor_ppm[2] * 1e-6) + eps[2] * dur;
    assert!((th[2] - simple).abs() < 1.0 * ARCSEC_RAD, "{} arcsec", (th[2] - simple) / ARCSEC_RAD);
    // Exactly: the true inertial angle is 360 deg about z plus the Earth
    // rate seen by the turning body, integrated here by the midpoint rule.
    let steps = 390_000;
    let h = dur / steps as f64;
    let mut theta = Vector3::new(0.0, 0.0, std::f64::consts::TAU);
    for k in 0..steps {
        let t = (k as f64 + 0.5) * h;
        let c = rot_up(tl.angles_deg(t).1 * DEG_RAD) * c0;
        theta += c.transpose() * earth_rate_n() * h;
    }
    let want = m * theta + eps * dur;
    for i in 0..3 {
        assert!((th[i] - want[i]).abs() < 0.01 * ARCSEC_RAD, "gyro {i}: {} arcsec off", (th[i] - want[i]) / ARCSEC_RAD);
    }
}

#[test]
fn dither_sums_to_zero_over_whole_periods() {
    let nom = ImuNominal::default();
    let c = level_c_b_n();
    let still = move |_t: f64| Pose::still(c);
    let mut with = ideal();
    with.dither.amplitude_arcsec = [400.0, 150.0, 250.0];
    with.dither.frequency_hz = [300.0, 420.0, 600.0];
    let without = ideal();
    let n = 20_000; // 10 s: whole periods of every dither frequency
    let mut a = SimImu::new(&with, site(), nom);
    let mut b = SimImu::new(&without, site(), nom);
    let mut peak = [0i32; 3];
    let (mut sa, mut sb) = ([0i64; 3], [0i64; 3]);
    for _ in 0..n {
        let (x, y) = (a.step(&still), b.step(&still));
        for i in 0..3 {
            sa[i] += x.gyro_counts[i] as i64;
            sb[i] += y.gyro_counts[i] as i64;
            peak[i] = peak[i].max((x.gyro_counts[i] - y.gyro_counts[i]).abs());
        }
    }
    let (ra, rb) = (a.quantisation_residue().0, b.quantisation_residue().0);
    for i in 0..3 {
        // The counts carry the dither: per-sample increments up to 2 A sin(pi f dt).
        let want_peak =
            2.0 * with.dither.amplitude_arcsec[i] * (std::f64::consts::PI * with.dither.frequency_hz[i] / 2000.0).sin()
                / 0.9;
        assert!((peak[i] as f64) > 0.9 * want_peak, "gyro {i}: peak {} vs {want_peak}", peak[i]);
        let diff = (sa[i] as f64 + ra[i]) - (sb[i] as f64 + rb[i]);
        assert!(diff.abs() < 1e-6, "gyro {i}: dither left {diff} pulses");
    }
}

#[test]
fn quantisation_residue_stays_below_one_pulse() {
    let nom = ImuNominal::default();
    let mut cfg = ideal();
    cfg.dither = SimConfig::default().dither;
    // Slow, odd rates so the fractions wander.
    let tl = quiet_table(&cfg, TableGeometry::default(), |b| {
        b.turn(TableAxis::Outer, 3.0 * 360.0 + 17.3, 3.7);
        b.turn(TableAxis::Inner, -290.0, 7.1);
    });
    let n = (tl.duration_s * 2000.0) as u64;
    assert!(n > 500_000);
    let mut imu = SimImu::new(&cfg, site(), nom);
    let (mut counts, mut truth) = ([0i64; 6], [0f64; 6]);
    let mut t_prev = 0.0;
    for k in 0..n {
        let s = imu.step(&tl);
        let tr = *imu.last_truth();
        let t = imu.time_s();
        for i in 0..3 {
            counts[i] += s.gyro_counts[i] as i64;
            counts[3 + i] += s.accel_counts[i] as i64;
            // Ideal unit: measured = truth + dither increments.
            let d = imu.dither_angle(i, t) - imu.dither_angle(i, t_prev);
            truth[i] += (tr.dtheta_rad[i] + d) / (nom.gyro_pulse_arcsec[i] * ARCSEC_RAD);
            truth[3 + i] += tr.dv_m_s[i] / nom.accel_pulse_m_s[i];
        }
        t_prev = t;
        if k % 997 == 0 || k == n - 1 {
            for j in 0..6 {
                let r = counts[j] as f64 - truth[j];
                assert!(r.abs() < 1.0, "channel {j} after {k} samples: {r} pulses");
            }
        }
    }
}

#[test]
fn absorbers_sag_toward_the_lateral_load_and_vibrate() {
    let nom = ImuNominal::default();
    // Inner axis 90 deg: the default mount puts body z horizontal, a full g lateral.
    let g = TableGeometry::default();
    let c = g.attitude(&g.c0(), 90.0, 0.0);
    let still = move |_t: f64| Pose::still(c);
    let mut sag = ideal();
    sag.rigid_mount = false;
    sag.absorber.vibration_rms_arcsec = 0.0;
    let mut imu = SimImu::new(&sag, site(), nom);
    let mut rigid = SimImu::new(&ideal(), site(), nom);
    imu.step(&still);
    rigid.step(&still);
    let (a, b) = (imu.last_truth().dv_m_s, rigid.last_truth().dv_m_s);
    let angle = a.normalize().cross(&b.normalize()).norm() / ARCSEC_RAD;
    assert!((angle - 60.0).abs() < 0.01, "sag {angle} arcsec");
    // Level: no lateral load, no sag.
    let level = level_c_b_n();
    let still = move |_t: f64| Pose::still(level);
    let mut imu = SimImu::new(&sag, site(), nom);
    imu.step(&still);
    assert!((imu.last_truth().c_b_n - level).norm() < 1e-12);

    // Vibration: RMS of the true attitude about the mount, per axis.
    let mut vib = ideal();
    vib.rigid_mount = false;
    vib.absorber.deflection_arcsec_per_g = 0.0;
    let mut imu = SimImu::new(&vib, site(), nom);
    let n = 200_000;
    let mut ss = Vector3::zeros();
    let mut gyro_sum = [0i64; 3];
    let mut first = None;
    for _ in 0..n {
        let s = imu.step(&still);
        let d = log_so3(&(level.transpose() * imu.last_truth().c_b_n));
        first.get_or_insert(d);
        ss += d.component_mul(&d);
        for i in 0..3 {
            gyro_sum[i] += s.gyro_counts[i] as i64;
        }
    }
    for i in 0..3 {
        let rms = (ss[i] / n as f64).sqrt() / ARCSEC_RAD;
        assert!((rms - 2.0).abs() < 0.4, "axis {i}: {rms} arcsec rms");
    }
    // The gyros feel it: counts equal Earth rate plus the net vibration angle
    // (from the end of the first sample: one sample's motion is unaccounted).
    let d_end = log_so3(&(level.transpose() * imu.last_truth().c_b_n));
    let w_b = level.transpose() * earth_rate_n();
    let res = imu.quantisation_residue().0;
    let first = first.unwrap_or_default();
    for i in 0..3 {
        let meas = (gyro_sum[i] as f64 + res[i]) * 0.9 * ARCSEC_RAD;
        let extra = (meas - w_b[i] * 100.0 - (d_end[i] - first[i])).abs() / ARCSEC_RAD;
        assert!(extra < 0.5, "axis {i}: {extra} arcsec unexplained");
    }
}

#[test]
fn gyros_off_reports_zero_counts_and_clear_bits() {
    let mut cfg = SimConfig::default();
    cfg.gyros_on = false;
    cfg.rigid_mount = true;
    let c = level_c_b_n();
    let still = move |_t: f64| Pose::still(c);
    let mut imu = SimImu::new(&cfg, site(), ImuNominal::default());
    for _ in 0..1000 {
        let s = imu.step(&still);
        assert_eq!(s.gyro_counts, [0; 3]);
        assert_eq!(s.status & (status::GYROS_VALID | status::DITHER_ON), 0);
        assert_eq!(s.status & status::ACCELS_VALID, status::ACCELS_VALID);
    }
}

#[test]
fn same_seed_same_samples_and_clock_in_frames() {
    let cfg = SimConfig::default();
    let c = level_c_b_n();
    let still = move |_t: f64| Pose::still(c);
    let mut a = SimImu::new(&cfg, site(), ImuNominal::default());
    let mut b = SimImu::new(&cfg, site(), ImuNominal::default());
    let mut other = SimImu::new(&SimConfig { seed: 2, ..cfg.clone() }, site(), ImuNominal::default());
    let mut differs = false;
    for k in 0..70_000u64 {
        let (x, y, z) = (a.step(&still), b.step(&still), other.step(&still));
        assert_eq!(x, y);
        differs |= x != z;
        assert_eq!(x.seq, (k % 65536) as u16);
        assert_eq!(x.t_us as u64, ((k + 1) * 500) % (1 << 32));
    }
    assert!(differs);
}

#[test]
fn lever_arm_adds_centripetal_and_tangential_acceleration() {
    let mut cfg = ideal();
    cfg.lever_arm_m = [0.1, 0.0, 0.0];
    // z up, body x along the inner axis: the outer turn spins the offset IMU about Up.
    let geometry =
        TableGeometry { inner_axis_body: [1.0, 0.0, 0.0], accel_limit_deg_s2: 10.0, ..TableGeometry::default() };
    let tl = quiet_table(&cfg, geometry, |b| {
        b.dwell(1.0);
        b.turn(TableAxis::Outer, 360.0, 20.0);
    });
    let mut imu = SimImu::new(&cfg, site(), ImuNominal::default());
    let dt = imu.sample_interval_s();
    let (w, alpha) = (20.0 * DEG_RAD, 10.0 * DEG_RAD);
    let (wn, wu) = (earth_rate_n()[1], earth_rate_n()[2]);
    let mut checked = (0, 0);
    for _ in 0..(tl.duration_s * 2000.0) as u64 {
        imu.step(&tl);
        let t = imu.time_s() - 0.5 * dt;
        let f = imu.last_truth().dv_m_s / dt;
        // f = a + 2 w_ie x v - g for the IMU centre circling at radius r:
        // radial (-x) centripetal w^2 r and Coriolis 2 W_up w r, tangential
        // (+y) alpha r, vertical Coriolis of W_north (below 2 W_n w r).
        let r = 0.1;
        let rate = if t < 3.0 { alpha * (t - 1.0) } else { w };
        if (t > 1.01 && t < 2.99) || (t > 3.01 && t < 15.0) {
            let tangential = if t < 3.0 { alpha * r } else { 0.0 };
            assert!((f.y - tangential).abs() < 1e-7, "t {t}: f_y {}", f.y);
            assert!((f.x + rate * rate * r + 2.0 * wu * rate * r).abs() < 1e-7, "t {t}: f_x {}", f.x);
            assert!((f.z - G_28_22_50M).abs() < 2.0 * wn * rate * r + 1e-7, "t {t}: f_z {}", f.z);
            if t < 3.0 {
                checked.0 += 1;
            } else {
                checked.1 += 1;
            }
        }
    }
    assert!(checked.0 > 3000 && checked.1 > 20000, "{checked:?}");
}

/// The simulated operator puts a face down with the named body axis at the
/// base's mark (north) within its heading error; without a mark, at any
/// heading.
#[test]
fn an_operator_told_a_mark_puts_that_axis_at_it() {
    use station_drivers::sim::OperatorTimelineBuilder;
    let cfg = SimConfig { seed: 5, ..SimConfig::default() };
    let sigma_deg = cfg.operator.heading_error_deg;
    let heading_off_north_deg = |c: &Matrix3<f64>, axis_b: [f64; 3]| {
        let v = c * Vector3::from(axis_b);
        v[0].atan2(v[1]).to_degrees().abs()
    };
    let faces: [([f64; 3], [f64; 3]); 6] = [
        ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]),
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for marked in [true, false] {
        let mut b = OperatorTimelineBuilder::new(&cfg);
        let mut ends = Vec::new();
        for (up, mark) in faces.iter().cycle().take(30) {
            b.reorient(*up, marked.then_some(*mark));
            b.dwell(10.0);
            ends.push((b.now_s() - 1.0, *up, *mark));
        }
        let (timeline, _, _) = b.finish();
        let mut worst: f64 = 0.0;
        for (t, up, mark) in ends {
            let c = timeline.pose(t).c_m_n;
            // The face is up (within the base's level error and no wobble at rest).
            assert!((c * Vector3::from(up))[2] > 0.999, "t {t}: {up:?} not up");
            worst = worst.max(heading_off_north_deg(&c, mark));
        }
        if marked {
            assert!(worst < 4.0 * sigma_deg, "marked: worst heading {worst:.1} deg off the mark");
        } else {
            assert!(worst > 30.0, "unmarked: every heading within {worst:.1} deg of north");
        }
    }
}
