//! `[sim]`: the simulated unit's true errors and the simulated world.
//!
//! Defaults: the paper's Table 1 gyro errors, a stage-2 accelerometer turn-on
//! bias of 1e-4 m/s^2, navigation-grade noise, dither, absorbers on, gyros on.
//! A stage-1 run (issue 6) sets `rigid_mount = true`, `gyros_on = false`.
//! The accelerometer errors of `[sim.accel]` are always in the readings,
//! whatever any store holds: the simulator tells the truth it is given.

use serde::{Deserialize, Serialize};

/// The six off-diagonal coefficients in arcsec, `xy` = row x (the sensing
/// axis), column y (the axis it is sensitive to); same keys as the result file (docs/icd.md section 5).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MisalignmentArcsec {
    pub xy: f64,
    pub xz: f64,
    pub yx: f64,
    pub yz: f64,
    pub zx: f64,
    pub zy: f64,
}

impl MisalignmentArcsec {
    pub const KEYS: [&'static str; 6] = ["xy", "xz", "yx", "yz", "zx", "zy"];

    pub fn to_array(&self) -> [f64; 6] {
        [self.xy, self.xz, self.yx, self.yz, self.zx, self.zy]
    }

    /// The 3x3 matrix with a zero diagonal in arcsec: `m[(row, col)]`.
    pub fn to_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(0.0, self.xy, self.xz, self.yx, 0.0, self.yz, self.zx, self.zy, 0.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random draw: same config + seed = bit-identical samples.
    pub seed: u64,
    /// Gyros running (stage 2). Off (stage 1): gyro counts 0, gyro valid and
    /// dither bits clear.
    pub gyros_on: bool,
    /// Bolted rigidly to the table (stage 1): no absorber deflection or vibration.
    pub rigid_mount: bool,
    /// From the rotation centre to the IMU centre, body axes, metres.
    pub lever_arm_m: [f64; 3],
    /// Live serving (`station sim serve`): IMU time runs this many times faster
    /// than the wall clock.
    pub speedup: f64,
    pub gyro: SimGyroConfig,
    pub accel: SimAccelConfig,
    pub dither: SimDitherConfig,
    pub absorber: SimAbsorberConfig,
    pub table: SimTableConfig,
    pub operator: SimOperatorConfig,
    pub temperature: SimTemperatureConfig,
    pub faults: SimFaultConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            gyros_on: true,
            rigid_mount: false,
            lever_arm_m: [0.0; 3],
            speedup: 50.0,
            gyro: SimGyroConfig::default(),
            accel: SimAccelConfig::default(),
            dither: SimDitherConfig::default(),
            absorber: SimAbsorberConfig::default(),
            table: SimTableConfig::default(),
            operator: SimOperatorConfig::default(),
            temperature: SimTemperatureConfig::default(),
            faults: SimFaultConfig::default(),
        }
    }
}

/// True gyro errors (docs/icd.md section 5: `w_meas = w + eps + dK w + M w`) and noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimGyroConfig {
    pub bias_deg_h: [f64; 3],
    pub scale_factor_ppm: [f64; 3],
    pub misalignment_arcsec: MisalignmentArcsec,
    /// Angle random walk, deg/sqrt(h).
    pub arw_deg_rth: f64,
    /// 1-sigma of a first-order Gauss-Markov bias wander (0: a constant bias,
    /// which is what the stage-2 filter models).
    pub bias_instability_deg_h: f64,
    pub bias_instability_tau_s: f64,
    /// Flicker (1/f) bias noise: the IEEE Std 952 bias instability
    /// coefficient B, deg/h (Allan deviation floor 0.664 B; 0: none).
    pub flicker_bias_deg_h: f64,
    /// Bias change per degC away from `temperature.start_c` (0: none).
    pub bias_temp_coeff_deg_h_per_c: f64,
}

impl Default for SimGyroConfig {
    fn default() -> Self {
        Self {
            bias_deg_h: [0.05; 3],
            scale_factor_ppm: [100.0, 50.0, 100.0],
            misalignment_arcsec: MisalignmentArcsec {
                xy: -57.58,
                xz: 112.83,
                yx: -21.66,
                yz: 25.26,
                zx: -13.88,
                zy: 141.09,
            },
            arw_deg_rth: 0.002,
            bias_instability_deg_h: 0.0,
            bias_instability_tau_s: 600.0,
            flicker_bias_deg_h: 0.0,
            bias_temp_coeff_deg_h_per_c: 0.0,
        }
    }
}

/// The three lower-triangular accelerometer misalignments in arcsec. The
/// body frame is defined by the accelerometers: the x accelerometer is along
/// body x, the y accelerometer in the body x-y plane, so `xy`, `xz`, `yz`
/// are zero by definition; `yx` = the y accelerometer's sensitivity to
/// specific force along x (row = the sensing axis, as everywhere).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LowerMisalignmentArcsec {
    pub yx: f64,
    pub zx: f64,
    pub zy: f64,
}

impl LowerMisalignmentArcsec {
    pub const KEYS: [&'static str; 3] = ["yx", "zx", "zy"];

    pub fn to_array(&self) -> [f64; 3] {
        [self.yx, self.zx, self.zy]
    }

    /// All six in the order `xy xz yx yz zx zy` (the upper three zero), as
    /// stage 1 fits them.
    pub fn full_array(&self) -> [f64; 6] {
        [0.0, 0.0, self.yx, 0.0, self.zx, self.zy]
    }

    /// The 3x3 matrix (zero diagonal and upper triangle) in arcsec.
    pub fn to_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(0.0, 0.0, 0.0, self.yx, 0.0, 0.0, self.zx, self.zy, 0.0)
    }
}

/// True accelerometer errors, always applied (docs/conventions.md, "Sensors"):
///
/// `f_meas(t) = bias + turn_on_bias + (I + dKa + Ma) f_acc(t - time_delay_s)`,
///
/// `f_acc_i` the specific force at accelerometer `i`'s own position: the x
/// accelerometer is at the IMU centre (the navigation point), the y and z
/// ones `lever_arm_y_m` / `lever_arm_z_m` from it (body axes), so
/// `f_acc_i = f_i + (w' x r_i + w x (w x r_i))_i` (the size effect).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimAccelConfig {
    /// The stage-2 power-on's bias relative to the stage-1 calibration (the
    /// turn-on repeatability that stage 2 estimates). Applied while
    /// `gyros_on`; a stage-1 run (gyros off) is the reference power-on.
    pub turn_on_bias_m_s2: [f64; 3],
    /// The reference power-on's bias (what stage 1 measures).
    pub bias_m_s2: [f64; 3],
    pub scale_factor_ppm: [f64; 3],
    pub misalignment_arcsec: LowerMisalignmentArcsec,
    /// Position of the y accelerometer relative to the x one, body axes, m.
    pub lever_arm_y_m: [f64; 3],
    /// Position of the z accelerometer relative to the x one, body axes, m.
    pub lever_arm_z_m: [f64; 3],
    /// How late the accelerometer channel is relative to the gyros, s.
    pub time_delay_s: f64,
    /// Velocity random walk, ug/sqrt(Hz).
    pub vrw_ug_rthz: f64,
    /// Flicker (1/f) bias noise: the IEEE Std 952 bias instability
    /// coefficient B, ug (Allan deviation floor 0.664 B; 0: none).
    pub flicker_bias_ug: f64,
}

impl Default for SimAccelConfig {
    fn default() -> Self {
        Self {
            turn_on_bias_m_s2: [1.0e-4; 3],
            bias_m_s2: [0.0; 3],
            scale_factor_ppm: [0.0; 3],
            misalignment_arcsec: LowerMisalignmentArcsec::default(),
            lever_arm_y_m: [0.0; 3],
            lever_arm_z_m: [0.0; 3],
            time_delay_s: 0.0,
            vrw_ug_rthz: 10.0,
            flicker_bias_ug: 0.0,
        }
    }
}

impl SimAccelConfig {
    /// A unit with realistic accelerometer errors (the stage-1 examples and
    /// the extended model's tests): 100-300 ppm, 20-60 arcsec, accelerometers
    /// 1-2 cm apart, 0.2 ms late.
    pub fn realistic() -> Self {
        Self {
            bias_m_s2: [4.9e-4, -3.4e-4, 5.9e-4],
            scale_factor_ppm: [150.0, -220.0, 280.0],
            misalignment_arcsec: LowerMisalignmentArcsec { yx: 31.0, zx: -45.0, zy: 58.0 },
            lever_arm_y_m: [0.012, 0.004, -0.003],
            lever_arm_z_m: [-0.006, 0.015, 0.011],
            time_delay_s: 2.0e-4,
            ..Self::default()
        }
    }

    /// A unit with stage-1 errors only (bias, scale factor, misalignment; no
    /// size effect or delay): the stage-1 tests' unit.
    pub fn stage1_example() -> Self {
        Self {
            bias_m_s2: [4.9e-4, -3.4e-4, 5.9e-4],
            scale_factor_ppm: [60.0, -35.0, 80.0],
            misalignment_arcsec: LowerMisalignmentArcsec { yx: 31.0, zx: 18.0, zy: -36.0 },
            ..Self::default()
        }
    }

    /// Whether any error beyond the biases is present (scale factor,
    /// misalignment, size effect, delay).
    pub fn has_linear_errors(&self) -> bool {
        self.scale_factor_ppm != [0.0; 3]
            || self.misalignment_arcsec != LowerMisalignmentArcsec::default()
            || self.lever_arm_y_m != [0.0; 3]
            || self.lever_arm_z_m != [0.0; 3]
            || self.time_delay_s != 0.0
    }
}

/// Mechanical dither, added to the counted angle of each gyro.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimDitherConfig {
    /// Peak dither angle per gyro, arcsec (0 to 400).
    pub amplitude_arcsec: [f64; 3],
    /// Dither frequency per gyro, Hz (300 to 600).
    pub frequency_hz: [f64; 3],
}

impl Default for SimDitherConfig {
    fn default() -> Self {
        Self { amplitude_arcsec: [150.0; 3], frequency_hz: [380.0, 420.0, 460.0] }
    }
}

/// Shock absorbers between the IMU and the table top.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimAbsorberConfig {
    /// Static tilt per g of gravity load lateral to body z (the IMU's centre
    /// of mass sits above the mounts along +z, so it sags toward the load).
    pub deflection_arcsec_per_g: f64,
    pub resonance_hz: f64,
    /// Damping ratio of the angular vibration.
    pub damping: f64,
    /// RMS of the random angular vibration per axis, arcsec.
    pub vibration_rms_arcsec: f64,
}

impl Default for SimAbsorberConfig {
    fn default() -> Self {
        Self { deflection_arcsec_per_g: 60.0, resonance_hz: 35.0, damping: 0.1, vibration_rms_arcsec: 2.0 }
    }
}

/// The simulated rate table's own imperfection and identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimTableConfig {
    /// RMS attitude error of the table (axis wobble, encoder error) per axis
    /// component, arcsec: repeatable with the axis angles, unknown to the
    /// station. A precise table: a few arcsec.
    pub attitude_error_arcsec: f64,
    /// `*IDN?` reply fields.
    pub serial: String,
}

impl Default for SimTableConfig {
    fn default() -> Self {
        Self { attitude_error_arcsec: 2.0, serial: "SIM0001".into() }
    }
}

/// The human who turns the unit when `table.kind = "none"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimOperatorConfig {
    /// A hand turn takes the nominal time times a factor drawn from
    /// 1 +- this (uniform).
    pub rate_spread: f64,
    /// 1-sigma of the angle actually turned minus the angle asked for, deg.
    pub angle_error_deg: f64,
    /// Peak tilt wobble during a hand turn, deg.
    pub tilt_deg: f64,
    /// Tilt of the "leveled" base, deg (constant for the run).
    pub level_error_deg: f64,
    /// Time to pick the unit up and put it down on another face, s.
    pub reorient_s: f64,
    /// How high the unit is lifted during a re-mount, m.
    pub lift_m: f64,
    /// 1-sigma of the heading a re-mount puts the unit down at, when the
    /// prompt names the body axis to point at the base's mark, deg.
    pub heading_error_deg: f64,
}

impl Default for SimOperatorConfig {
    fn default() -> Self {
        Self {
            rate_spread: 0.25,
            angle_error_deg: 2.0,
            tilt_deg: 0.3,
            level_error_deg: 0.05,
            reorient_s: 15.0,
            lift_m: 0.1,
            heading_error_deg: 5.0,
        }
    }
}

/// IMU temperature: a warm-up from `start_c` by `rise_c` with a time constant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimTemperatureConfig {
    pub start_c: f64,
    pub rise_c: f64,
    pub time_constant_s: f64,
}

impl Default for SimTemperatureConfig {
    fn default() -> Self {
        Self { start_c: 25.0, rise_c: 5.0, time_constant_s: 1800.0 }
    }
}

/// Fault injection for tests. All off by default.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimFaultConfig {
    /// Probability that a sample is lost (its `seq` is skipped).
    pub drop_probability: f64,
    /// Bursts of consecutive lost samples, per minute of IMU time (a link
    /// that stalls: a USB adapter's latency spike, a CAN bus-off).
    pub drop_bursts_per_min: f64,
    /// Samples lost in each burst.
    pub drop_burst_samples: u32,
    /// Probability that a frame has one byte corrupted (serial output only).
    pub corrupt_probability: f64,
    /// Bursts of random bytes between frames, per minute of IMU time.
    pub garbage_bursts_per_min: f64,
    /// Length of a garbage burst, bytes.
    pub garbage_burst_bytes: u32,
    /// `sim serve`: the mock serial device disappears at this IMU time, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vanish_at_s: Option<f64>,
    /// ... and comes back after this many wall-clock seconds.
    pub vanish_for_s: f64,
    /// The simulated table latches a fault halfway through its N-th
    /// commanded move (1-based).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table_fault_on_move: Option<u32>,
    /// The simulated table's N-th move stops short and never reaches position.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table_stall_on_move: Option<u32>,
    /// Live server only: the table top is knocked after the N-th position
    /// demand (1-based): 20 s (IMU time) after the station reads that axis
    /// back in position it starts to rock by 200 arcsec at 0.5 Hz, until the
    /// next position demand, so the unit moves during the dwell there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub knock_on_move: Option<u32>,
    /// ... and after each following demand, this many demands in all
    /// (absent: 1; a large number keeps knocking: a persistent disturbance).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub knock_moves: Option<u32>,
}

impl SimConfig {
    /// Range checks; `fail(key, reason)` with the key relative to `[sim]`.
    pub fn check(&self, fail: &mut dyn FnMut(&str, String)) {
        let mut c = Check { fail };
        c.range3("lever_arm_m", self.lever_arm_m, -2.0, 2.0, "m");
        c.range("speedup", self.speedup, 0.01, 1000.0, "x real time");
        let g = &self.gyro;
        c.range3("gyro.bias_deg_h", g.bias_deg_h, -100.0, 100.0, "deg/h");
        c.range3("gyro.scale_factor_ppm", g.scale_factor_ppm, -10000.0, 10000.0, "ppm");
        c.mis("gyro.misalignment_arcsec", &g.misalignment_arcsec);
        c.range("gyro.arw_deg_rth", g.arw_deg_rth, 0.0, 1.0, "deg/sqrt(h)");
        c.range("gyro.bias_instability_deg_h", g.bias_instability_deg_h, 0.0, 10.0, "deg/h");
        c.range("gyro.bias_instability_tau_s", g.bias_instability_tau_s, 1.0, 1.0e6, "s");
        c.range("gyro.flicker_bias_deg_h", g.flicker_bias_deg_h, 0.0, 10.0, "deg/h");
        c.range("gyro.bias_temp_coeff_deg_h_per_c", g.bias_temp_coeff_deg_h_per_c, -1.0, 1.0, "deg/h per degC");
        let a = &self.accel;
        c.range3("accel.turn_on_bias_m_s2", a.turn_on_bias_m_s2, -0.1, 0.1, "m/s^2");
        c.range3("accel.bias_m_s2", a.bias_m_s2, -0.1, 0.1, "m/s^2");
        c.range3("accel.scale_factor_ppm", a.scale_factor_ppm, -10000.0, 10000.0, "ppm");
        for (k, v) in LowerMisalignmentArcsec::KEYS.iter().zip(a.misalignment_arcsec.to_array()) {
            c.range(&format!("accel.misalignment_arcsec.{k}"), v, -3600.0, 3600.0, "arcsec");
        }
        c.range3("accel.lever_arm_y_m", a.lever_arm_y_m, -0.2, 0.2, "m");
        c.range3("accel.lever_arm_z_m", a.lever_arm_z_m, -0.2, 0.2, "m");
        c.range("accel.time_delay_s", a.time_delay_s, 0.0, 0.01, "s");
        c.range("accel.vrw_ug_rthz", a.vrw_ug_rthz, 0.0, 10000.0, "ug/sqrt(Hz)");
        c.range("accel.flicker_bias_ug", a.flicker_bias_ug, 0.0, 10000.0, "ug");
        c.range3("dither.amplitude_arcsec", self.dither.amplitude_arcsec, 0.0, 400.0, "arcsec");
        c.range3("dither.frequency_hz", self.dither.frequency_hz, 300.0, 600.0, "Hz");
        let b = &self.absorber;
        c.range("absorber.deflection_arcsec_per_g", b.deflection_arcsec_per_g, 0.0, 3600.0, "arcsec/g");
        c.range("absorber.resonance_hz", b.resonance_hz, 1.0, 200.0, "Hz");
        c.range("absorber.damping", b.damping, 0.01, 2.0, "(damping ratio)");
        c.range("absorber.vibration_rms_arcsec", b.vibration_rms_arcsec, 0.0, 100.0, "arcsec");
        c.range("table.attitude_error_arcsec", self.table.attitude_error_arcsec, 0.0, 600.0, "arcsec");
        if self.table.serial.trim().is_empty() || self.table.serial.contains([',', '\r', '\n']) {
            c.fail("table.serial", "must be non-empty, without commas or line breaks".into());
        }
        let o = &self.operator;
        c.range("operator.rate_spread", o.rate_spread, 0.0, 0.9, "(fraction)");
        c.range("operator.angle_error_deg", o.angle_error_deg, 0.0, 20.0, "deg");
        c.range("operator.tilt_deg", o.tilt_deg, 0.0, 10.0, "deg");
        c.range("operator.level_error_deg", o.level_error_deg, 0.0, 2.0, "deg");
        c.range("operator.reorient_s", o.reorient_s, 1.0, 600.0, "s");
        c.range("operator.lift_m", o.lift_m, 0.0, 1.0, "m");
        c.range("operator.heading_error_deg", o.heading_error_deg, 0.0, 180.0, "deg");
        let t = &self.temperature;
        c.range("temperature.start_c", t.start_c, -40.0, 85.0, "degC");
        c.range("temperature.rise_c", t.rise_c, -50.0, 50.0, "degC");
        c.range("temperature.time_constant_s", t.time_constant_s, 1.0, 1.0e6, "s");
        let f = &self.faults;
        c.range("faults.drop_probability", f.drop_probability, 0.0, 0.5, "(probability)");
        c.range("faults.drop_bursts_per_min", f.drop_bursts_per_min, 0.0, 6000.0, "per minute");
        c.range("faults.drop_burst_samples", f.drop_burst_samples as f64, 0.0, 1.0e6, "samples");
        c.range("faults.corrupt_probability", f.corrupt_probability, 0.0, 0.5, "(probability)");
        c.range("faults.garbage_bursts_per_min", f.garbage_bursts_per_min, 0.0, 6000.0, "per minute");
        c.range("faults.garbage_burst_bytes", f.garbage_burst_bytes as f64, 0.0, 100_000.0, "bytes");
        if let Some(v) = f.vanish_at_s {
            c.range("faults.vanish_at_s", v, 0.0, 1.0e6, "s");
        }
        c.range("faults.vanish_for_s", f.vanish_for_s, 0.0, 3600.0, "s");
        for (key, n) in [
            ("faults.table_fault_on_move", f.table_fault_on_move),
            ("faults.table_stall_on_move", f.table_stall_on_move),
            ("faults.knock_on_move", f.knock_on_move),
            ("faults.knock_moves", f.knock_moves),
        ] {
            if n == Some(0) {
                c.fail(key, "moves are counted from 1".into());
            }
        }
    }
}

struct Check<'a> {
    fail: &'a mut dyn FnMut(&str, String),
}

impl Check<'_> {
    fn fail(&mut self, key: &str, reason: String) {
        (self.fail)(key, reason)
    }

    fn range(&mut self, key: &str, v: f64, lo: f64, hi: f64, unit: &str) {
        if !v.is_finite() || v < lo || v > hi {
            self.fail(key, format!("{v} is out of range: expected {lo} to {hi} {unit}"));
        }
    }

    fn range3(&mut self, key: &str, v: [f64; 3], lo: f64, hi: f64, unit: &str) {
        for (i, x) in v.iter().enumerate() {
            self.range(&format!("{key}[{i}]"), *x, lo, hi, unit);
        }
    }

    fn mis(&mut self, key: &str, m: &MisalignmentArcsec) {
        for (k, v) in MisalignmentArcsec::KEYS.iter().zip(m.to_array()) {
            self.range(&format!("{key}.{k}"), v, -3600.0, 3600.0, "arcsec");
        }
    }
}
