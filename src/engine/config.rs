//! What the engine knows of the station's config: the site, the sensor
//! (`[imu]`), the filter's tuning (`[filter]`) and whether the station strips
//! the dither ([`EngineConfig`], built by `Config::engine`). The engine checks
//! and reads only this.

use serde::{Deserialize, Serialize};

use super::check::{Checker, ConfigIssue};

/// What the filter's process noise (ARW, VRW), and so every sigma, rests on
/// (`filter.noise`, docs/noise.md "The calibration's own noise").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseSource {
    /// `imu.arw_deg_rth` and `imu.vrw_ug_rthz`.
    #[default]
    Datasheet,
    /// Estimated from the run's own dwells (the largest axis of each triad).
    Measured,
}

/// The stage-2 error model (docs/method.md section 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FilterModel {
    /// The paper's 21 states: gyro bias, scale factor, misalignment and the
    /// accelerometer turn-on bias (the accelerometers otherwise from stage 1).
    #[default]
    Paper21,
    /// The 21 plus the accelerometer scale factor (3), lower-triangular
    /// misalignment (3), size effect (6) and delay (1): the whole unit.
    Extended,
}

impl FilterModel {
    pub fn name(self) -> &'static str {
        match self {
            FilterModel::Paper21 => "paper21",
            FilterModel::Extended => "extended",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// `"paper21"` or `"extended"`.
    pub model: FilterModel,
    /// `"datasheet"` or `"measured"`.
    pub noise: NoiseSource,
    /// Navigation / filter rate after dither stripping and decimation.
    /// Must divide `imu.sample_rate_hz` by an integer.
    pub nav_rate_hz: f64,
    /// Dither-stripping FIR: the band passed flat (motion lives far below).
    pub fir_passband_hz: f64,
    /// Dither-stripping FIR: rejection starts here and holds up to Nyquist.
    /// RLG dither is 300-600 Hz; the filter does not need the exact frequencies.
    pub fir_stopband_hz: f64,
    /// Design rejection of the FIR in the stopband (verified on the final
    /// integer taps when the front-end is built).
    pub fir_rejection_db: f64,
    /// Lost samples up to this many in a row are bridged from a model of
    /// the motion (and dither) fitted to the samples around the gap; a
    /// longer gap restarts the navigation (re-aligned at the next dwell,
    /// parameter estimates kept).
    pub max_bridge_samples: u32,
    /// The band the dither frequencies lie in, Hz (the bridge searches it).
    pub dither_band_hz: [f64; 2],
    /// Stillness: sub-window over which mean rate and specific force are taken.
    pub still_subwindow_s: f64,
    /// Stillness: an increment is still only if every sub-window this far
    /// before and after it is quiet (the bounded look-ahead).
    pub still_margin_s: f64,
    /// Stillness: the mean angular rate of a quiet sub-window stays below this.
    /// Earth rate (0.004 deg/s) and absorber vibration are well below it.
    pub still_rate_deg_s: f64,
    /// Stillness: the mean specific force of a quiet sub-window differs from
    /// the previous sub-window's by less than this.
    pub still_accel_change_m_s2: f64,
    /// Kalman predict/update rate (the navigation runs at `nav_rate_hz`;
    /// the transition is accumulated exactly in between).
    pub kf_rate_hz: f64,
    /// Coarse alignment uses up to this much of the first still dwell.
    pub coarse_align_s: f64,
    /// A still dwell shorter than this cannot align (wait for a longer one).
    pub min_align_s: f64,
    /// Zero-velocity measurement noise (1-sigma): residual real motion of a
    /// still unit on its absorbers, and pulse quantisation.
    pub zupt_sigma_m_s: f64,
    /// Prior 1-sigma of the states.
    pub prior_velocity_m_s: f64,
    pub prior_level_arcsec: f64,
    pub prior_heading_deg: f64,
    pub prior_accel_bias_m_s2: f64,
    pub prior_gyro_bias_deg_h: f64,
    pub prior_scale_factor_ppm: f64,
    pub prior_misalignment_arcsec: f64,
    /// Extended model: prior 1-sigma of the accelerometer states (without a
    /// stage-1 record; with one, the record's sigmas).
    pub prior_accel_scale_factor_ppm: f64,
    pub prior_accel_misalignment_arcsec: f64,
    pub prior_accel_lever_arm_m: f64,
    pub prior_accel_time_delay_s: f64,
    /// Random-walk process noise on the parameter states (slow drift over a
    /// run), per sqrt(hour).
    pub walk_gyro_bias_deg_h_rth: f64,
    pub walk_accel_bias_m_s2_rth: f64,
    pub walk_scale_factor_ppm_rth: f64,
    pub walk_misalignment_arcsec_rth: f64,
    /// A state whose final sigma is above this fraction of its prior is
    /// reported as unobservable (no value).
    pub unobservable_sigma_ratio: f64,
    /// A change of the body up-axis line by more than this between still
    /// dwells starts a new step (up -> -up, a half turn, does not).
    pub step_up_change_deg: f64,
    /// An `Estimate` event this often (IMU time).
    pub estimate_interval_s: f64,
    /// Passes over a recorded capture (replay): pass n+1 applies pass n's estimates.
    pub passes: u32,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            model: FilterModel::Paper21,
            noise: NoiseSource::Datasheet,
            nav_rate_hz: 200.0,
            fir_passband_hz: 60.0,
            fir_stopband_hz: 300.0,
            fir_rejection_db: 90.0,
            max_bridge_samples: 200,
            dither_band_hz: [300.0, 600.0],
            still_subwindow_s: 0.2,
            still_margin_s: 0.4,
            still_rate_deg_s: 0.05,
            still_accel_change_m_s2: 0.02,
            kf_rate_hz: 20.0,
            coarse_align_s: 60.0,
            min_align_s: 10.0,
            zupt_sigma_m_s: 3e-4,
            prior_velocity_m_s: 0.01,
            prior_level_arcsec: 120.0,
            prior_heading_deg: 2.0,
            prior_accel_bias_m_s2: 1e-3,
            prior_gyro_bias_deg_h: 0.5,
            prior_scale_factor_ppm: 500.0,
            prior_misalignment_arcsec: 300.0,
            prior_accel_scale_factor_ppm: 1000.0,
            prior_accel_misalignment_arcsec: 300.0,
            prior_accel_lever_arm_m: 0.05,
            prior_accel_time_delay_s: 1e-3,
            walk_gyro_bias_deg_h_rth: 1e-4,
            walk_accel_bias_m_s2_rth: 1e-7,
            walk_scale_factor_ppm_rth: 0.01,
            walk_misalignment_arcsec_rth: 0.01,
            unobservable_sigma_ratio: 0.2,
            step_up_change_deg: 30.0,
            estimate_interval_s: 1.0,
            passes: 2,
        }
    }
}

impl FilterConfig {
    pub fn check(&self, c: &mut Checker) {
        c.range("nav_rate_hz", self.nav_rate_hz, 10.0, 1000.0, "Hz");
        c.range("fir_passband_hz", self.fir_passband_hz, 1.0, 1000.0, "Hz");
        c.range("fir_stopband_hz", self.fir_stopband_hz, 2.0, 2000.0, "Hz");
        if self.fir_stopband_hz <= self.fir_passband_hz {
            c.fail("fir_stopband_hz", "must be above fir_passband_hz");
        }
        c.range("fir_rejection_db", self.fir_rejection_db, 40.0, 150.0, "dB");
        c.range("max_bridge_samples", self.max_bridge_samples as f64, 0.0, 2000.0, "samples");
        c.range("dither_band_hz", self.dither_band_hz[0], 1.0, 5000.0, "Hz");
        c.range(
            "dither_band_hz",
            self.dither_band_hz[1],
            self.dither_band_hz[0] + 1.0,
            5000.0,
            "Hz (above the band's low end)",
        );
        c.range("still_subwindow_s", self.still_subwindow_s, 0.02, 5.0, "s");
        c.range("still_margin_s", self.still_margin_s, 0.0, 10.0, "s");
        c.range("still_rate_deg_s", self.still_rate_deg_s, 0.005, 10.0, "deg/s");
        c.range("still_accel_change_m_s2", self.still_accel_change_m_s2, 1e-4, 10.0, "m/s^2");
        c.range("kf_rate_hz", self.kf_rate_hz, 0.1, self.nav_rate_hz.max(0.1), "Hz (at most filter.nav_rate_hz)");
        c.range("coarse_align_s", self.coarse_align_s, 1.0, 3600.0, "s");
        c.range(
            "min_align_s",
            self.min_align_s,
            0.5,
            self.coarse_align_s.max(0.5),
            "s (at most filter.coarse_align_s)",
        );
        c.range("zupt_sigma_m_s", self.zupt_sigma_m_s, 1e-7, 1.0, "m/s");
        c.range("prior_velocity_m_s", self.prior_velocity_m_s, 1e-6, 10.0, "m/s");
        c.range("prior_level_arcsec", self.prior_level_arcsec, 0.1, 36000.0, "arcsec");
        c.range("prior_heading_deg", self.prior_heading_deg, 0.001, 30.0, "deg");
        c.range("prior_accel_bias_m_s2", self.prior_accel_bias_m_s2, 1e-7, 1.0, "m/s^2");
        c.range("prior_gyro_bias_deg_h", self.prior_gyro_bias_deg_h, 1e-5, 100.0, "deg/h");
        c.range("prior_scale_factor_ppm", self.prior_scale_factor_ppm, 0.01, 1e5, "ppm");
        c.range("prior_misalignment_arcsec", self.prior_misalignment_arcsec, 0.01, 1e5, "arcsec");
        c.range("prior_accel_scale_factor_ppm", self.prior_accel_scale_factor_ppm, 0.01, 1e5, "ppm");
        c.range("prior_accel_misalignment_arcsec", self.prior_accel_misalignment_arcsec, 0.01, 1e5, "arcsec");
        c.range("prior_accel_lever_arm_m", self.prior_accel_lever_arm_m, 1e-5, 1.0, "m");
        c.range("prior_accel_time_delay_s", self.prior_accel_time_delay_s, 1e-7, 0.1, "s");
        c.range("walk_gyro_bias_deg_h_rth", self.walk_gyro_bias_deg_h_rth, 0.0, 10.0, "deg/h/sqrt(h)");
        c.range("walk_accel_bias_m_s2_rth", self.walk_accel_bias_m_s2_rth, 0.0, 0.1, "m/s^2/sqrt(h)");
        c.range("walk_scale_factor_ppm_rth", self.walk_scale_factor_ppm_rth, 0.0, 1000.0, "ppm/sqrt(h)");
        c.range("walk_misalignment_arcsec_rth", self.walk_misalignment_arcsec_rth, 0.0, 1000.0, "arcsec/sqrt(h)");
        c.range("unobservable_sigma_ratio", self.unobservable_sigma_ratio, 1e-6, 1.0, "(fraction of the prior sigma)");
        c.range("step_up_change_deg", self.step_up_change_deg, 1.0, 180.0, "deg");
        c.range("estimate_interval_s", self.estimate_interval_s, 0.01, 3600.0, "s");
        c.range("passes", self.passes as f64, 1.0, 10.0, "passes");
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiteConfig {
    /// Geodetic latitude, degrees north.
    pub latitude_deg: f64,
    /// Height above the ellipsoid, metres.
    pub height_m: f64,
    /// Measured local gravity; when absent, WGS-84 normal gravity.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gravity_m_s2: Option<f64>,
}

impl Default for SiteConfig {
    fn default() -> Self {
        Self { latitude_deg: 28.22, height_m: 50.0, gravity_m_s2: None }
    }
}

impl SiteConfig {
    pub fn check(&self, c: &mut Checker) {
        // Near the poles, gyrocompass alignment has no heading information.
        c.range("latitude_deg", self.latitude_deg, -85.0, 85.0, "deg");
        c.range("height_m", self.height_m, -500.0, 10000.0, "m");
        if let Some(g) = self.gravity_m_s2 {
            c.range("gravity_m_s2", g, 9.76, 9.84, "m/s^2");
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    pub model: String,
    pub serial_number: String,
    pub sample_rate_hz: f64,
    /// Nominal gyro pulse weights, arcsec per pulse.
    pub gyro_pulse_arcsec: [f64; 3],
    /// Nominal accelerometer pulse weights, m/s per pulse.
    pub accel_pulse_m_s: [f64; 3],
    /// Gyro angle random walk from the data sheet, deg/sqrt(h).
    pub arw_deg_rth: f64,
    /// Accelerometer velocity random walk, ug/sqrt(Hz).
    pub vrw_ug_rthz: f64,
    /// The largest angular rate the gyro counters can report, dither
    /// included, deg/s: a sample whose counts exceed it is corrupt (treated
    /// as lost and bridged), whatever its CRC says.
    pub gyro_range_deg_s: f64,
    /// The largest specific force the accelerometer counters can report, m/s^2.
    pub accel_range_m_s2: f64,
    /// Data sheet: 1-sigma of the accelerometer scale factor and of the
    /// (lower-triangular) misalignment of an uncalibrated unit. `paper21`
    /// without a stage-1 record carries them as consider parameters, so its
    /// gyro sigmas are honest (0: the data sheet claims perfect accelerometers).
    pub accel_scale_factor_sigma_ppm: f64,
    pub accel_misalignment_sigma_arcsec: f64,
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            model: "RLG-IMU".into(),
            serial_number: "SN0001".into(),
            sample_rate_hz: 2000.0,
            gyro_pulse_arcsec: [0.9; 3],
            accel_pulse_m_s: [1.0e-5; 3],
            arw_deg_rth: 0.002,
            vrw_ug_rthz: 10.0,
            gyro_range_deg_s: 1000.0,
            accel_range_m_s2: 200.0,
            accel_scale_factor_sigma_ppm: 0.0,
            accel_misalignment_sigma_arcsec: 0.0,
        }
    }
}

impl ImuConfig {
    pub fn check(&self, c: &mut Checker) {
        if let Err(e) = crate::result::check_model(&self.model) {
            c.fail("model", e);
        }
        if let Err(e) = crate::result::check_serial_number(&self.serial_number) {
            c.fail("serial_number", e);
        }
        c.range("sample_rate_hz", self.sample_rate_hz, 100.0, 4000.0, "Hz");
        c.range3("gyro_pulse_arcsec", self.gyro_pulse_arcsec, 1e-3, 100.0, "arcsec/pulse");
        c.range3("accel_pulse_m_s", self.accel_pulse_m_s, 1e-8, 1e-2, "m/s per pulse");
        c.range("arw_deg_rth", self.arw_deg_rth, 1e-6, 1.0, "deg/sqrt(h)");
        c.range("vrw_ug_rthz", self.vrw_ug_rthz, 0.01, 10000.0, "ug/sqrt(Hz)");
        c.range("accel_scale_factor_sigma_ppm", self.accel_scale_factor_sigma_ppm, 0.0, 1e5, "ppm");
        c.range("accel_misalignment_sigma_arcsec", self.accel_misalignment_sigma_arcsec, 0.0, 1e5, "arcsec");
        c.range("gyro_range_deg_s", self.gyro_range_deg_s, 1.0, 1.0e5, "deg/s");
        c.range("accel_range_m_s2", self.accel_range_m_s2, 1.0, 1.0e5, "m/s^2");
    }
}

/// The engine's whole config: what `Engine`, its front-end and its filter
/// read, and all the engine checks. A station's `Config::engine()` builds it;
/// nothing else of `station.toml` (sockets, store, table, web) can stop the
/// engine from starting.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineConfig {
    pub site: SiteConfig,
    pub imu: ImuConfig,
    pub filter: FilterConfig,
    /// Strip the mechanical dither in the front-end (`interface.strip_dither`
    /// as resolved for the interface: on for serial and sim, off for CAN).
    pub strip_dither: bool,
}

impl Default for EngineConfig {
    /// The default station's: the default interface (the simulator's serial
    /// stream) carries the dither, so the engine strips it.
    fn default() -> Self {
        Self {
            site: SiteConfig::default(),
            imu: ImuConfig::default(),
            filter: FilterConfig::default(),
            strip_dither: true,
        }
    }
}

impl EngineConfig {
    /// The range problems of the engine's keys, under their `station.toml`
    /// names; empty when the engine can run.
    pub fn check(&self) -> Vec<ConfigIssue> {
        let mut c = Checker::new();
        c.section("site", |c| self.site.check(c));
        c.section("imu", |c| self.imu.check(c));
        c.section("filter", |c| self.filter.check(c));
        c.issues
    }
}
