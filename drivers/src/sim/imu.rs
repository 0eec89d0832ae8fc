//! The simulated IMU: true increments from the motion, then the unit's
//! errors, noise, dither, absorbers, temperature and pulse quantisation.
//!
//! Truth per sample `[t0, t1]`:
//! - angle: the body's rotation relative to inertial space over the sample,
//!   from the attitudes at its ends: `dtheta = log(C_b^n(t0)^T exp([w_ie^n] dt) C_b^n(t1))`
//!   (the navigation frame turns with the Earth at `w_ie^n`). Within one
//!   0.5 ms sample the rate's direction barely turns, so this equals the
//!   integral of `w_ib^b` to far below the resolution of calibration.
//! - velocity: `integral of f^b dt`, `f^b = C_n^b (a^n + 2 w_ie^n x v^n - g^n)`, by
//!   Simpson's rule on the sample's ends and middle. Each accelerometer
//!   reads its own axis of the specific force at its own position (the y and
//!   z ones `sim.accel.lever_arm_y_m` / `_z_m` from the x one, which is at the
//!   IMU centre): the size effect, exact from the motion by differentiating
//!   each position as for the mount lever arm.
//! - accelerometer delay `sim.accel.time_delay_s = (n + a) dt`: the sample's
//!   true increment is that of `[t0 - tau, t1 - tau]`, interpolated from the
//!   increments `n` and `n + 1` samples back, `(1 - a) dv[k-n] + a dv[k-n-1]`
//!   (exact for a linearly varying specific force).

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::config::SimConfig;
use super::flicker::FlickerBias;
use super::world::{exp_so3, log_so3, Site, ARCSEC_RAD, DEG_RAD, G0_M_S2};
use crate::imu::{status, Sample};

/// Where the mount (the table top the absorbers sit on) is at time `t_s`:
/// its attitude `C_m^n` (equal to the body attitude with the absorbers at
/// rest), and the velocity and acceleration of its rotation centre relative
/// to the Earth (zero on a table; an operator lifts the unit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub c_m_n: Matrix3<f64>,
    pub vel_n_m_s: Vector3<f64>,
    pub accel_n_m_s2: Vector3<f64>,
}

impl Pose {
    pub fn still(c_m_n: Matrix3<f64>) -> Self {
        Self { c_m_n, vel_n_m_s: Vector3::zeros(), accel_n_m_s2: Vector3::zeros() }
    }
}

/// A motion the IMU can follow. `pose` is called with non-decreasing times
/// (and, with a lever arm, up to 0.2 ms either side of them).
pub trait Motion {
    fn pose(&self, t_s: f64) -> Pose;
}

impl<F: Fn(f64) -> Pose> Motion for F {
    fn pose(&self, t_s: f64) -> Pose {
        self(t_s)
    }
}

/// The unit's nominal data (from `[imu]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuNominal {
    pub sample_rate_hz: f64,
    pub gyro_pulse_arcsec: [f64; 3],
    pub accel_pulse_m_s: [f64; 3],
}

impl Default for ImuNominal {
    fn default() -> Self {
        Self { sample_rate_hz: 2000.0, gyro_pulse_arcsec: [0.9; 3], accel_pulse_m_s: [1.0e-5; 3] }
    }
}

/// The error-free increments of the last sample and the true attitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthIncrement {
    /// Rotation of the body relative to inertial space over the sample, body axes.
    pub dtheta_rad: Vector3<f64>,
    /// Integral of specific force over the sample, body axes.
    pub dv_m_s: Vector3<f64>,
    /// True body attitude at the end of the sample.
    pub c_b_n: Matrix3<f64>,
}

/// Angular vibration on the absorbers: per axis a resonator driven by white
/// noise, as an AR(2) process on a half-sample grid.
#[derive(Debug, Clone)]
struct Vibration {
    a1: f64,
    a2: f64,
    b: f64,
    x: [Vector3<f64>; 2],
}

impl Vibration {
    fn new(resonance_hz: f64, damping: f64, rms_rad: f64, h_s: f64) -> Self {
        let wn = std::f64::consts::TAU * resonance_hz;
        let z = damping.min(0.999);
        let r = (-z * wn * h_s).exp();
        let wd = wn * (1.0 - z * z).sqrt();
        let a1 = 2.0 * r * (wd * h_s).cos();
        let a2 = -r * r;
        // Stationary variance of x = a1 x' + a2 x'' + b w is
        // b^2 (1 - a2) / ((1 + a2)((1 - a2)^2 - a1^2)).
        let gain = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2).powi(2) - a1 * a1));
        let b = rms_rad / gain.sqrt();
        Self { a1, a2, b, x: [Vector3::zeros(); 2] }
    }

    fn next(&mut self, rng: &mut ChaCha8Rng) -> Vector3<f64> {
        let w = Vector3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal));
        let x = self.x[1] * self.a1 + self.x[0] * self.a2 + w * self.b;
        self.x = [self.x[1], x];
        x
    }
}

/// Finite-difference step for the lever-arm kinematics.
const LEVER_H_S: f64 = 2.0e-4;

pub struct SimImu {
    site: Site,
    nominal: ImuNominal,
    dt_s: f64,
    k: u64,
    gyros_on: bool,
    rigid: bool,
    lever_m: Vector3<f64>,
    g_n: Vector3<f64>,
    w_ie_n: Vector3<f64>,
    /// `exp([w_ie^n] dt)`: the navigation frame's turn over one sample.
    earth_turn: Matrix3<f64>,
    gyro_m: Matrix3<f64>,
    gyro_bias_rad_s: Vector3<f64>,
    arw_rad: f64,
    gm_sigma_rad_s: f64,
    gm_phi: f64,
    gm_rad_s: Vector3<f64>,
    bias_temp_rad_s_per_c: f64,
    gyro_flicker_rad_s: Option<FlickerBias>,
    accel_flicker_m_s2: Option<FlickerBias>,
    accel_m: Matrix3<f64>,
    accel_bias_m_s2: Vector3<f64>,
    /// Positions of the y and z accelerometers relative to the x one (body).
    accel_arm_m: [Vector3<f64>; 2],
    /// Accelerometer delay as whole samples and a fraction.
    delay_whole: usize,
    delay_frac: f64,
    /// The absorber sway at the end of the last sample and its rate over
    /// it (the size effect of the sway: the accelerometers ride the body).
    sway: Option<(Vector3<f64>, Vector3<f64>)>,
    /// The last `delay_whole + 2` true velocity increments, newest last.
    dv_history: std::collections::VecDeque<Vector3<f64>>,
    vrw_m_s: f64,
    dither_amp_rad: [f64; 3],
    dither_hz: [f64; 3],
    dither_phase: [f64; 3],
    dither_prev_rad: [f64; 3],
    deflection_rad_per_m_s2: f64,
    vibration: Option<Vibration>,
    temp: (f64, f64, f64),
    gyro_rem: [f64; 3],
    accel_rem: [f64; 3],
    rng: ChaCha8Rng,
    /// Body attitude and specific force at the start of the next sample.
    prev: Option<(Matrix3<f64>, Vector3<f64>)>,
    last: TruthIncrement,
}

impl SimImu {
    pub fn new(cfg: &SimConfig, site: Site, nominal: ImuNominal) -> Self {
        let dt_s = 1.0 / nominal.sample_rate_hz;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let g = &cfg.gyro;
        let dk = Matrix3::from_diagonal(&Vector3::from(g.scale_factor_ppm).map(|p| p * 1e-6));
        let gyro_m = Matrix3::identity() + dk + g.misalignment_arcsec.to_matrix() * ARCSEC_RAD;
        let deg_h = DEG_RAD / 3600.0;
        let a = &cfg.accel;
        let dka = Matrix3::from_diagonal(&Vector3::from(a.scale_factor_ppm).map(|p| p * 1e-6));
        let accel_m = Matrix3::identity() + dka + a.misalignment_arcsec.to_matrix() * ARCSEC_RAD;
        let mut accel_bias = Vector3::from(a.bias_m_s2);
        let delay_samples = a.time_delay_s.max(0.0) / dt_s;
        let delay_whole = delay_samples.floor() as usize;
        if cfg.gyros_on {
            accel_bias += Vector3::from(a.turn_on_bias_m_s2);
        }
        let w_ie_n = site.earth_rate_n();
        let gm_sigma = g.bias_instability_deg_h * deg_h;
        let gm_rad_s = if gm_sigma > 0.0 {
            Vector3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal)) * gm_sigma
        } else {
            Vector3::zeros()
        };
        let dither_phase = [0; 3].map(|_| rng.random_range(0.0..std::f64::consts::TAU));
        let dither_amp_rad = cfg.dither.amplitude_arcsec.map(|a| a * ARCSEC_RAD);
        let b = &cfg.absorber;
        let mut vibration = (!cfg.rigid_mount && b.vibration_rms_arcsec > 0.0)
            .then(|| Vibration::new(b.resonance_hz, b.damping, b.vibration_rms_arcsec * ARCSEC_RAD, dt_s / 2.0));
        if let Some(v) = vibration.as_mut() {
            // Start in the stationary state: many resonance decay times.
            let n = (20.0 / (b.damping * b.resonance_hz) / dt_s) as usize + 100;
            for _ in 0..n {
                v.next(&mut rng);
            }
        }
        let t = &cfg.temperature;
        let mut imu = Self {
            site,
            nominal,
            dt_s,
            k: 0,
            gyros_on: cfg.gyros_on,
            rigid: cfg.rigid_mount,
            lever_m: Vector3::from(cfg.lever_arm_m),
            g_n: site.gravity_n(),
            w_ie_n,
            earth_turn: exp_so3(&(w_ie_n * dt_s)),
            gyro_m,
            gyro_bias_rad_s: Vector3::from(g.bias_deg_h) * deg_h,
            arw_rad: g.arw_deg_rth * DEG_RAD / 60.0 * dt_s.sqrt(),
            gm_sigma_rad_s: gm_sigma,
            gm_phi: (-dt_s / g.bias_instability_tau_s).exp(),
            gm_rad_s,
            bias_temp_rad_s_per_c: g.bias_temp_coeff_deg_h_per_c * deg_h,
            gyro_flicker_rad_s: (g.flicker_bias_deg_h > 0.0)
                .then(|| FlickerBias::new(g.flicker_bias_deg_h * deg_h, dt_s, cfg.seed, 1)),
            accel_flicker_m_s2: (a.flicker_bias_ug > 0.0)
                .then(|| FlickerBias::new(a.flicker_bias_ug * 1e-6 * G0_M_S2, dt_s, cfg.seed, 2)),
            accel_m,
            accel_bias_m_s2: accel_bias,
            accel_arm_m: [Vector3::from(a.lever_arm_y_m), Vector3::from(a.lever_arm_z_m)],
            delay_whole,
            delay_frac: delay_samples - delay_whole as f64,
            dv_history: std::collections::VecDeque::with_capacity(delay_whole + 3),
            sway: None,
            vrw_m_s: a.vrw_ug_rthz * 1e-6 * G0_M_S2 * dt_s.sqrt(),
            dither_amp_rad,
            dither_hz: cfg.dither.frequency_hz,
            dither_phase,
            dither_prev_rad: [0.0; 3],
            deflection_rad_per_m_s2: if cfg.rigid_mount {
                0.0
            } else {
                b.deflection_arcsec_per_g * ARCSEC_RAD / site.gravity_m_s2
            },
            vibration,
            temp: (t.start_c, t.rise_c, t.time_constant_s),
            gyro_rem: [0.0; 3],
            accel_rem: [0.0; 3],
            rng,
            prev: None,
            last: TruthIncrement { dtheta_rad: Vector3::zeros(), dv_m_s: Vector3::zeros(), c_b_n: Matrix3::identity() },
        };
        imu.dither_prev_rad = [0, 1, 2].map(|i| imu.dither_angle(i, 0.0));
        imu
    }

    pub fn sample_interval_s(&self) -> f64 {
        self.dt_s
    }

    /// IMU time at the end of the last sample produced.
    pub fn time_s(&self) -> f64 {
        self.k as f64 * self.dt_s
    }

    /// Samples produced so far.
    pub fn samples(&self) -> u64 {
        self.k
    }

    pub fn site(&self) -> &Site {
        &self.site
    }

    /// The error-free truth of the last sample.
    pub fn last_truth(&self) -> &TruthIncrement {
        &self.last
    }

    /// Remaining fraction of a pulse not yet output, per channel (|r| <= 0.5).
    pub fn quantisation_residue(&self) -> ([f64; 3], [f64; 3]) {
        (self.gyro_rem, self.accel_rem)
    }

    /// The dither angle of gyro `i` at time `t_s`, rad.
    pub fn dither_angle(&self, i: usize, t_s: f64) -> f64 {
        // Phase from the fractional cycle count keeps precision over hours.
        // (`x - floor(x)` is `rem_euclid(1.0)` bit for bit, without the
        // software `fmod`.)
        let x = self.dither_hz[i] * t_s;
        let cycles = x - x.floor();
        self.dither_amp_rad[i] * (std::f64::consts::TAU * cycles + self.dither_phase[i]).sin()
    }

    pub fn temperature_c(&self, t_s: f64) -> f64 {
        let (start, rise, tau) = self.temp;
        start + rise * (1.0 - (-t_s / tau).exp())
    }

    /// Acceleration and velocity (n, relative to the Earth) of the point
    /// `lever` (fixed in the mount, from its rotation centre), from the
    /// mount's pose `p` and its attitudes `side` at `t_s -+ LEVER_H_S`
    /// (given whenever a lever is not zero).
    fn point_motion(
        p: &Pose,
        side: Option<&(Matrix3<f64>, Matrix3<f64>)>,
        lever: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let mut accel_n = p.accel_n_m_s2;
        let mut vel_n = p.vel_n_m_s;
        if let (true, Some((c_before, c_after))) = (*lever != Vector3::zeros(), side) {
            // Differentiate its position numerically.
            let h = LEVER_H_S;
            let r0 = c_before * lever;
            let r1 = p.c_m_n * lever;
            let r2 = c_after * lever;
            accel_n += (r2 - 2.0 * r1 + r0) / (h * h);
            vel_n += (r2 - r0) / (2.0 * h);
        }
        (accel_n, vel_n)
    }

    /// Body attitude and specific force (body axes) at `t_s`, with the
    /// absorber rotation `delta` (rad, body axes) from vibration. Component
    /// `i` of the force is what accelerometer `i` feels at its own position
    /// (the size effect; the arms ride the mount, the sway's share of it is
    /// below the noise).
    fn body_state<M: Motion>(&self, m: &M, t_s: f64, vib: Vector3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
        let p = m.pose(t_s);
        // The attitudes either side, once for every lever (the mount's and
        // each accelerometer's).
        let levered = self.lever_m != Vector3::zeros() || self.accel_arm_m.iter().any(|a| *a != Vector3::zeros());
        let side = levered.then(|| (m.pose(t_s - LEVER_H_S).c_m_n, m.pose(t_s + LEVER_H_S).c_m_n));
        let (accel_n, vel_n) = Self::point_motion(&p, side.as_ref(), &self.lever_m);
        let c_b_n = if self.rigid {
            p.c_m_n
        } else {
            // Static sag toward the lateral gravity load (mass centre above
            // the mounts along +z), plus the vibration.
            let g_m = p.c_m_n.transpose() * self.g_n;
            let sag = Vector3::z().cross(&g_m) * self.deflection_rad_per_m_s2;
            p.c_m_n * exp_so3(&(sag + vib))
        };
        let f_n = accel_n + 2.0 * self.w_ie_n.cross(&vel_n) - self.g_n;
        let mut f_b = c_b_n.transpose() * f_n;
        for (k, arm) in self.accel_arm_m.iter().enumerate() {
            if *arm != Vector3::zeros() {
                let (a_n, v_n) = Self::point_motion(&p, side.as_ref(), &(self.lever_m + arm));
                let f_n_i = a_n + 2.0 * self.w_ie_n.cross(&v_n) - self.g_n;
                f_b[k + 1] = (c_b_n.transpose() * f_n_i)[k + 1];
            }
        }
        (c_b_n, f_b)
    }

    /// The accelerometers' true increment, `time_delay_s` late.
    fn delayed(&mut self, dv: Vector3<f64>) -> Vector3<f64> {
        if self.delay_whole == 0 && self.delay_frac == 0.0 {
            return dv;
        }
        self.dv_history.push_back(dv);
        while self.dv_history.len() > self.delay_whole + 2 {
            self.dv_history.pop_front();
        }
        // Before enough history the unit is still: the oldest stands in.
        let len = self.dv_history.len();
        let back = |n: usize| self.dv_history[len.saturating_sub(1 + n)];
        back(self.delay_whole) * (1.0 - self.delay_frac) + back(self.delay_whole + 1) * self.delay_frac
    }

    fn next_vibration(&mut self) -> Vector3<f64> {
        match self.vibration.as_mut() {
            Some(v) => v.next(&mut self.rng),
            None => Vector3::zeros(),
        }
    }

    fn normal3(&mut self) -> Vector3<f64> {
        Vector3::new(self.rng.sample(StandardNormal), self.rng.sample(StandardNormal), self.rng.sample(StandardNormal))
    }

    /// Produce the next sample, following `motion`.
    pub fn step<M: Motion>(&mut self, motion: &M) -> Sample {
        let dt = self.dt_s;
        let t0 = self.k as f64 * dt;
        let t1 = (self.k + 1) as f64 * dt;
        let tm = 0.5 * (t0 + t1);
        let (c0, f0) = match self.prev {
            Some(p) => p,
            None => {
                let v = self.vibration.as_ref().map_or(Vector3::zeros(), |v| v.x[1]);
                self.body_state(motion, t0, v)
            }
        };
        let vm = self.next_vibration();
        let (_, fm) = self.body_state(motion, tm, vm);
        let v1 = self.next_vibration();
        let (c1, f1) = self.body_state(motion, t1, v1);
        self.prev = Some((c1, f1));

        let dtheta = log_so3(&(c0.transpose() * self.earth_turn * c1));
        let mut dv = (f0 + fm * 4.0 + f1) * (dt / 6.0);
        if self.vibration.is_some() && self.accel_arm_m.iter().any(|a| *a != Vector3::zeros()) {
            // The sway's own size effect, w' x r integrated over the sample:
            // the change of the sway rate (central differences on the
            // vibration's half-sample grid; its w x (w x r) is below 1e-8 m/s^2).
            let v0 = self.sway.map_or_else(|| self.vibration.as_ref().map_or(Vector3::zeros(), |v| v.x[1]), |s| s.0);
            let rate = (v1 - v0) / dt;
            if let Some((_, prev_rate)) = self.sway {
                let d_rate = rate - prev_rate;
                for (k, arm) in self.accel_arm_m.iter().enumerate() {
                    dv[k + 1] += d_rate.cross(arm)[k + 1];
                }
            }
            self.sway = Some((v1, rate));
        }
        self.last = TruthIncrement { dtheta_rad: dtheta, dv_m_s: dv, c_b_n: c1 };

        let temp_c = self.temperature_c(t1);
        let mut gyro_counts = [0i32; 3];
        let mut st = status::ACCELS_VALID;
        if self.gyros_on {
            st = status::NOMINAL;
            if self.gm_sigma_rad_s > 0.0 {
                let q = self.gm_sigma_rad_s * (1.0 - self.gm_phi * self.gm_phi).sqrt();
                self.gm_rad_s = self.gm_rad_s * self.gm_phi + self.normal3() * q;
            }
            let flicker = self.gyro_flicker_rad_s.as_mut().map_or(Vector3::zeros(), FlickerBias::next_bias);
            let bias = self.gyro_bias_rad_s
                + self.gm_rad_s
                + flicker
                + Vector3::repeat(self.bias_temp_rad_s_per_c * (temp_c - self.temp.0));
            let noise = self.normal3() * self.arw_rad;
            let meas = self.gyro_m * dtheta + bias * dt + noise;
            for i in 0..3 {
                let d = self.dither_angle(i, t1);
                let inc = meas[i] + (d - self.dither_prev_rad[i]);
                self.dither_prev_rad[i] = d;
                gyro_counts[i] =
                    quantise(&mut self.gyro_rem[i], inc / (self.nominal.gyro_pulse_arcsec[i] * ARCSEC_RAD));
            }
        }
        let noise = self.normal3() * self.vrw_m_s;
        let dv_late = self.delayed(dv);
        let flicker = self.accel_flicker_m_s2.as_mut().map_or(Vector3::zeros(), FlickerBias::next_bias);
        let meas = self.accel_m * dv_late + (self.accel_bias_m_s2 + flicker) * dt + noise;
        let mut accel_counts = [0i32; 3];
        for i in 0..3 {
            accel_counts[i] = quantise(&mut self.accel_rem[i], meas[i] / self.nominal.accel_pulse_m_s[i]);
        }
        self.k += 1;
        let t_us = ((self.k as f64 * 1e6 / self.nominal.sample_rate_hz).round() as u64 & 0xFFFF_FFFF) as u32;
        Sample {
            seq: ((self.k - 1) & 0xFFFF) as u16,
            t_us,
            gyro_counts,
            accel_counts,
            temp_centi_c: (temp_c * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16,
            status: st,
        }
    }
}

/// Whole pulses out, the fraction carried: the sum of the output never
/// differs from the sum of the input by more than half a pulse.
fn quantise(rem: &mut f64, pulses: f64) -> i32 {
    let v = *rem + pulses;
    let n = v.round().clamp(i32::MIN as f64, i32::MAX as f64);
    *rem = v - n;
    n as i32
}
