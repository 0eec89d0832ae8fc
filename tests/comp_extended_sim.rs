//! The compensation file of an extended-model calibration (`station.comp/2`)
//! applied to the simulated unit's own raw output: per family (accelerometer
//! scale factor, misalignment, size effect, delay), the increments come out
//! closer to the simulator's truth with the family compensated than without
//! it, and further with its sign flipped (so a sign error in the file or in
//! its equations fails).
//!
//! The unit: `SimAccelConfig::realistic()` (150-280 ppm, 31-58 arcsec,
//! accelerometers 1-2 cm apart, 0.2 ms late), realistic noise, dither and
//! absorbers, the default lab path on the two-axis table, no stage 1, one
//! seed. The truth at the navigation point (the x accelerometer) comes from
//! a twin of the unit with its accelerometers at one point: the same
//! motion, noise and gyro output, checked sample by sample.

mod seeds_support;

use nalgebra::{Matrix3, Vector3};
use station::drivers::sim::SimImu;
use station::engine::{calibrate, FilterModel};
use station::export::{export, Compensation, Format, IncrementCompensator, COMP_FORMAT_2};
use station::simrun::{self, PathMotion};
use station_drivers::sim::SimAccelConfig;

const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;
/// Navigation increments of 10 samples (200 Hz, the station's nav rate).
const NAV_SAMPLES: usize = 10;
/// Residuals are compared summed over 0.25 s windows (50 increments): the
/// pulse quantisation telescopes, the noise is 5e-5 m/s.
const WINDOW_INCREMENTS: usize = 50;

/// A variant of the file: one family left out (`scale = 0`) or its sign
/// flipped (`scale = -1`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Family {
    ScaleFactor,
    Misalignment,
    SizeEffect,
    Delay,
}

fn variant(c: &Compensation, family: Family, scale: f64) -> Compensation {
    let mut v = c.clone();
    let accel = v.accel.as_mut().unwrap();
    // No stage 1: C = A2^-1, A2 = I + dKa + Ma (Ma lower triangular).
    let a = accel.matrix.try_inverse().unwrap();
    let k = a - Matrix3::identity();
    let diag = Matrix3::from_diagonal(&k.diagonal());
    let x = v.accel_extended.as_mut().unwrap();
    match family {
        Family::ScaleFactor => accel.matrix = (a - diag + diag * scale).try_inverse().unwrap(),
        Family::Misalignment => accel.matrix = (Matrix3::identity() + diag + (k - diag) * scale).try_inverse().unwrap(),
        Family::SizeEffect => {
            x.lever_arm_y_m *= scale;
            x.lever_arm_z_m *= scale;
        }
        Family::Delay => x.time_delay_s *= scale,
    }
    v
}

/// Sum of squared window residuals (m/s)^2 and the window count, still and
/// turning windows apart.
#[derive(Debug, Default, Clone, Copy)]
struct Residuals {
    still_ss: f64,
    still_n: usize,
    turning_ss: f64,
    turning_n: usize,
}

impl Residuals {
    fn still_rms(&self) -> f64 {
        (self.still_ss / (3 * self.still_n.max(1)) as f64).sqrt()
    }
    fn turning_rms(&self) -> f64 {
        (self.turning_ss / (3 * self.turning_n.max(1)) as f64).sqrt()
    }
}

#[test]
fn comp2_of_an_extended_calibration_brings_the_raw_output_to_the_truth_per_family() {
    let mut cfg = seeds_support::realistic(1);
    cfg.sim.accel = SimAccelConfig::realistic();
    cfg.filter.model = FilterModel::Extended;
    let (samples, _) = simrun::simulate_to_vec(&cfg).expect("simulate the lab path");
    let result =
        calibrate(&cfg.engine(), None, cfg.filter.passes, |_| Ok::<_, String>(samples.iter().copied()), &mut |_, _| {})
            .expect("calibrate");
    let text = export(&result, Format::Comp).expect("a compensation file from an extended result");
    let comp = Compensation::parse(&text).unwrap();
    assert_eq!(comp.format(), COMP_FORMAT_2);
    let mut variants: Vec<(String, Compensation)> = vec![("full".into(), comp.clone())];
    let families = [Family::ScaleFactor, Family::Misalignment, Family::SizeEffect, Family::Delay];
    for f in families {
        variants.push((format!("{f:?} left out"), variant(&comp, f, 0.0)));
        variants.push((format!("{f:?} sign flipped"), variant(&comp, f, -1.0)));
    }
    let mut compensators: Vec<IncrementCompensator> =
        variants.iter().map(|(_, c)| IncrementCompensator::new(c)).collect();
    let mut residuals = vec![Residuals::default(); variants.len()];

    // The twin: every accelerometer at the x one's place; its truth is the
    // specific force at the navigation point.
    let mut twin_cfg = cfg.sim.clone();
    twin_cfg.accel.lever_arm_y_m = [0.0; 3];
    twin_cfg.accel.lever_arm_z_m = [0.0; 3];
    let (PathMotion::Table(motion), _, _, _) = simrun::lay_out(&cfg).unwrap() else { panic!("a table path") };
    let mut twin = SimImu::new(&twin_cfg, simrun::site(&cfg.site), simrun::imu_nominal(&cfg.imu));
    let dt = twin.sample_interval_s();
    let gpulse = Vector3::from(cfg.imu.gyro_pulse_arcsec) * ARCSEC;
    let apulse = Vector3::from(cfg.imu.accel_pulse_m_s);
    // The gyro output owes the dither angle (not a rotation of the case) and
    // the fraction of a pulse not yet output: the same in the twin.
    let gyro_carry = |imu: &SimImu, t: f64| {
        let grem = imu.quantisation_residue().0;
        Vector3::from_fn(|i, _| imu.dither_angle(i, t) - grem[i] * gpulse[i])
    };
    let mut carry_start = gyro_carry(&twin, 0.0);
    let (mut graw, mut araw, mut gtrue, mut atrue) =
        (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
    let mut window_err = vec![Vector3::<f64>::zeros(); variants.len()];
    let (mut window_max_rate, mut window_turn_rad, mut increments) = (0.0f64, 0.0, 0);
    for (k, s) in samples.iter().enumerate() {
        let t = twin.step(motion.as_ref());
        assert_eq!(t.gyro_counts, s.gyro_counts, "sample {k}: the twin is the unit (same motion, noise, gyros)");
        graw += Vector3::from_fn(|i, _| s.gyro_counts[i] as f64).component_mul(&gpulse);
        araw += Vector3::from_fn(|i, _| s.accel_counts[i] as f64).component_mul(&apulse);
        gtrue += twin.last_truth().dtheta_rad;
        atrue += twin.last_truth().dv_m_s;
        if (k + 1) % NAV_SAMPLES != 0 {
            continue;
        }
        let t_end = (k + 1) as f64 * dt;
        let inc_dt = NAV_SAMPLES as f64 * dt;
        let carry_end = gyro_carry(&twin, t_end);
        let gmeas = graw - (carry_end - carry_start);
        carry_start = carry_end;
        window_max_rate = window_max_rate.max(gtrue.norm() / inc_dt);
        window_turn_rad += gtrue.norm();
        for (c, e) in compensators.iter_mut().zip(window_err.iter_mut()) {
            let (_, dv) = c.apply(&gmeas, &araw, inc_dt);
            *e += dv - atrue;
        }
        (graw, araw, gtrue, atrue) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        increments += 1;
        if increments % WINDOW_INCREMENTS != 0 {
            continue;
        }
        let window_s = WINDOW_INCREMENTS as f64 * inc_dt;
        // Still: under 0.5 deg/s throughout (Earth rate and absorber sway);
        // turning: over 10 deg/s on average.
        let still = window_max_rate < 0.5f64.to_radians();
        let turning = window_turn_rad / window_s > 10f64.to_radians();
        for (r, e) in residuals.iter_mut().zip(window_err.iter_mut()) {
            if still {
                r.still_ss += e.norm_squared();
                r.still_n += 1;
            } else if turning {
                r.turning_ss += e.norm_squared();
                r.turning_n += 1;
            }
            *e = Vector3::zeros();
        }
        (window_max_rate, window_turn_rad) = (0.0, 0.0);
    }
    let full = residuals[0];
    let vrw_window_m_s = cfg.sim.accel.vrw_ug_rthz * 1e-6 * 9.80665 * (WINDOW_INCREMENTS as f64 * 0.005).sqrt();
    eprintln!(
        "windows of 0.25 s: {} still, {} turning; velocity noise alone {:.2e} m/s per axis",
        full.still_n, full.turning_n, vrw_window_m_s
    );
    for ((name, _), r) in variants.iter().zip(&residuals) {
        eprintln!("  {name:28} rms residual still {:.3e} m/s, turning {:.3e} m/s", r.still_rms(), r.turning_rms());
    }
    assert!(full.still_n > 1000 && full.turning_n > 500, "{full:?}");
    // Fully compensated, the still windows are at the sensor noise: no
    // error of the unit is left there.
    assert!(full.still_rms() < 1.3 * vrw_window_m_s, "still residual {:.3e} m/s", full.still_rms());
    for (i, f) in families.iter().enumerate() {
        let (out, flipped) = (&residuals[1 + 2 * i], &residuals[2 + 2 * i]);
        // Scale factor and misalignment show on the still faces through
        // gravity; the size effect and the delay only while turning.
        let (rms_full, rms_out, rms_flipped) = match f {
            Family::ScaleFactor | Family::Misalignment => (full.still_rms(), out.still_rms(), flipped.still_rms()),
            Family::SizeEffect | Family::Delay => (full.turning_rms(), out.turning_rms(), flipped.turning_rms()),
        };
        assert!(
            rms_full < rms_out && rms_out < rms_flipped,
            "{f:?}: residual {rms_full:.3e} m/s compensated, {rms_out:.3e} left out, {rms_flipped:.3e} sign flipped"
        );
        // The family's own error is well above the noise: leaving it out
        // costs at least twice the compensated residual.
        assert!(rms_out > 2.0 * rms_full, "{f:?}: {rms_out:.3e} left out vs {rms_full:.3e} compensated");
    }
}
