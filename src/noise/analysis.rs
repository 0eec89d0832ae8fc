//! The analysis of a record: its still stretches, their Allan curves and
//! fitted noise terms per triad, with intervals.

use serde::Serialize;

use super::allan::{cluster_sizes, overlapping_avar, AllanPoint};
use super::bootstrap::{self, BootstrapSpec, TermIntervals};
use super::config::NoiseConfig;
use super::fit::{fit, is_positive, AllanTerms};
use crate::engine::frontend::NavIncrement;

/// Base interval of the plain (unaveraged) Allan curve.
pub const PLAIN_TAU0_S: f64 = 0.05;
/// A tau is used while the record holds at least this many independent
/// cluster differences.
pub const MIN_CLUSTERS: f64 = 3.0;
const DEG_H_PER_RAD_S: f64 = 180.0 / std::f64::consts::PI * 3600.0;
const UG_PER_M_S2: f64 = 1.0 / crate::engine::units::UG_M_S2;

#[derive(Debug, thiserror::Error)]
pub enum NoiseError {
    #[error("no still stretch of at least {min_s} s in the record (still in all: {still_s:.0} s in {stretches} stretches): record the unit still on its mount for longer, or lower noise.min_stretch_s")]
    NoStill { min_s: f64, still_s: f64, stretches: usize },
}

/// One still stretch: the cumulative angle (rad) and velocity (m/s) per axis.
#[derive(Debug, Clone, Default)]
struct Stretch {
    t_start_s: f64,
    settle_left: usize,
    increments: usize,
    cum: [f64; 6],
    plain: Vec<[f64; 6]>,
    window_sum: [f64; 6],
    window_n: usize,
    averaged: Vec<[f64; 6]>,
}

/// The still stretches of a record, as they come.
#[derive(Debug, Clone)]
pub struct StillStretches {
    cfg: NoiseConfig,
    dt_s: Option<f64>,
    plain_stride: usize,
    window_increments: usize,
    current: Option<Stretch>,
    done: Vec<Stretch>,
    short_still_s: f64,
}

impl StillStretches {
    pub fn new(cfg: &NoiseConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            dt_s: None,
            plain_stride: 1,
            window_increments: 1,
            current: None,
            done: Vec::new(),
            short_still_s: 0.0,
        }
    }

    pub fn push(&mut self, inc: &NavIncrement) {
        if inc.gap || !inc.still || !inc.gyro_valid || !is_positive(inc.dt_s) {
            self.close();
            return;
        }
        let dt = *self.dt_s.get_or_insert(inc.dt_s);
        if (inc.dt_s - dt).abs() > 1e-6 * dt {
            // The increments' spacing changed: a new stretch, never a mixed one.
            self.close();
            self.dt_s = Some(inc.dt_s);
        }
        let dt = self.dt_s.unwrap_or(inc.dt_s);
        self.plain_stride = ((PLAIN_TAU0_S / dt).round() as usize).max(1);
        self.window_increments = ((self.cfg.angle_average_s / dt).round() as usize).max(1);
        let settle = (self.cfg.settle_s / dt).round() as usize;
        let s = self.current.get_or_insert_with(|| Stretch {
            t_start_s: inc.t_s,
            settle_left: settle,
            ..Default::default()
        });
        if s.settle_left > 0 {
            s.settle_left -= 1;
            return;
        }
        if s.increments == 0 {
            s.t_start_s = inc.t_s;
            s.plain.push([0.0; 6]);
        }
        for i in 0..3 {
            s.cum[i] += inc.dtheta_rad[i];
            s.cum[3 + i] += inc.dv_m_s[i];
        }
        s.increments += 1;
        if s.increments.is_multiple_of(self.plain_stride) {
            s.plain.push(s.cum);
        }
        for i in 0..6 {
            s.window_sum[i] += s.cum[i];
        }
        s.window_n += 1;
        if s.window_n == self.window_increments {
            let n = s.window_n as f64;
            s.averaged.push(s.window_sum.map(|v| v / n));
            s.window_sum = [0.0; 6];
            s.window_n = 0;
        }
    }

    fn close(&mut self) {
        if let Some(s) = self.current.take() {
            let len_s = s.increments as f64 * self.dt_s.unwrap_or(0.0);
            if len_s >= self.cfg.min_stretch_s {
                self.done.push(s);
            } else {
                self.short_still_s += len_s;
            }
        }
    }

    /// The stretches kept: `(start time s, length s)`.
    pub fn stretches(&self) -> Vec<(f64, f64)> {
        let dt = self.dt_s.unwrap_or(0.0);
        self.done.iter().map(|s| (s.t_start_s, s.increments as f64 * dt)).collect()
    }

    /// The record is over: analyse what was still.
    pub fn finish(mut self) -> Result<NoiseAnalysis, NoiseError> {
        self.close();
        let dt = self.dt_s.unwrap_or(0.0);
        let still_s: f64 = self.done.iter().map(|s| s.increments as f64 * dt).sum();
        if self.done.is_empty() {
            return Err(NoiseError::NoStill {
                min_s: self.cfg.min_stretch_s,
                still_s: self.short_still_s,
                stretches: 0,
            });
        }
        let window_s = self.window_increments as f64 * dt;
        let plain_tau0_s = self.plain_stride as f64 * dt;
        let triad = |first: usize, to_unit: f64, seed: u64| {
            let series = |pick: &dyn Fn(&Stretch) -> &Vec<[f64; 6]>, axis: usize| -> Vec<Vec<f64>> {
                self.done.iter().map(|s| pick(s).iter().map(|v| v[first + axis] * to_unit).collect()).collect()
            };
            analyse_triad(
                std::array::from_fn(|a| series(&|s: &Stretch| &s.averaged, a)),
                std::array::from_fn(|a| series(&|s: &Stretch| &s.plain, a)),
                window_s,
                plain_tau0_s,
                &self.cfg,
                seed,
            )
        };
        Ok(NoiseAnalysis {
            still_s,
            stretches: self.stretches(),
            short_still_s: self.short_still_s,
            window_s,
            confidence: self.cfg.confidence,
            gyro: triad(0, DEG_H_PER_RAD_S, 0x6770),
            accel: triad(3, UG_PER_M_S2, 0xACCE),
        })
    }
}

/// One triad's curves and terms, rate unit U (deg/h or ug), tau in s.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TriadNoise {
    /// The averaged-angle Allan variance (U^2) per axis: what the fit uses.
    pub averaged: [Vec<AllanPoint>; 3],
    /// The plain Allan variance (U^2) per axis, from `PLAIN_TAU0_S`.
    pub plain: [Vec<AllanPoint>; 3],
    /// Fitted to `averaged` (coefficients squared: U^2 s^2, U^2 s, U^2, U^2/s).
    pub terms: [AllanTerms; 3],
    /// Fitted to `plain`: its Q is the bounded angle noise as recorded.
    pub plain_terms: [AllanTerms; 3],
    /// Per axis, per term (Q U s, N U sqrt(s), B U, K U/sqrt(s)).
    pub intervals: [TermIntervals; 3],
    /// Whether the record was long enough to fit the rate random walk.
    pub rrw_fitted: bool,
    /// The longest tau used, s.
    pub max_tau_s: f64,
}

impl TriadNoise {
    /// Term `t`'s coefficient (not squared) per axis.
    pub fn coefficient(&self, t: usize) -> [f64; 3] {
        self.terms.map(|c| c.as_array()[t].sqrt())
    }
}

fn analyse_triad(
    averaged: [Vec<Vec<f64>>; 3],
    plain: [Vec<Vec<f64>>; 3],
    window_s: f64,
    plain_tau0_s: f64,
    cfg: &NoiseConfig,
    seed: u64,
) -> TriadNoise {
    let lens: Vec<usize> = averaged[0].iter().map(Vec::len).collect();
    let sizes = cluster_sizes(&lens, MIN_CLUSTERS);
    let plain_lens: Vec<usize> = plain[0].iter().map(Vec::len).collect();
    let plain_sizes = cluster_sizes(&plain_lens, MIN_CLUSTERS);
    let curve = |series: &Vec<Vec<f64>>, tau0: f64, sizes: &[usize]| {
        let refs: Vec<&[f64]> = series.iter().map(Vec::as_slice).collect();
        overlapping_avar(&refs, tau0, sizes)
    };
    let averaged_pts: [Vec<AllanPoint>; 3] = std::array::from_fn(|a| curve(&averaged[a], window_s, &sizes));
    // The fit uses one point per octave: overlapping estimates closer than
    // that are so correlated that, weighted as independent, they let a
    // spurious term trade against a real one.
    let fit_sizes: Vec<usize> = sizes.iter().copied().filter(|m| m.is_power_of_two()).collect();
    let octaves = |pts: &[AllanPoint], tau0: f64| -> Vec<AllanPoint> {
        pts.iter().filter(|p| ((p.tau_s / tau0).round() as usize).is_power_of_two()).copied().collect()
    };
    let plain_pts: [Vec<AllanPoint>; 3] = std::array::from_fn(|a| curve(&plain[a], plain_tau0_s, &plain_sizes));
    let max_tau_s = sizes.last().map_or(0.0, |&m| m as f64 * window_s);
    let with_rrw = max_tau_s >= cfg.rrw_min_tau_s;
    let terms: [AllanTerms; 3] =
        std::array::from_fn(|a| fit(&octaves(&averaged_pts[a], window_s), window_s, with_rrw).unwrap_or_default());
    let plain_terms: [AllanTerms; 3] =
        std::array::from_fn(|a| fit(&octaves(&plain_pts[a], plain_tau0_s), 0.0, with_rrw).unwrap_or_default());
    let spec = BootstrapSpec {
        stretch_windows: &lens,
        window_s,
        sizes: &fit_sizes,
        runs: cfg.bootstrap_runs,
        confidence: cfg.confidence,
        seed,
        with_rrw,
    };
    // No runs: point estimates only (a calibration's dwell noise).
    let intervals = if cfg.bootstrap_runs == 0 { Default::default() } else { bootstrap::intervals(&terms, &spec) };
    TriadNoise {
        averaged: averaged_pts,
        plain: plain_pts,
        terms,
        plain_terms,
        intervals,
        rrw_fitted: with_rrw,
        max_tau_s,
    }
}

/// What a record says about the unit's noise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoiseAnalysis {
    /// Still time used, s.
    pub still_s: f64,
    /// The stretches used: (start s, length s).
    pub stretches: Vec<(f64, f64)>,
    /// Still time in stretches too short to use, s.
    pub short_still_s: f64,
    /// The averaging window, s.
    pub window_s: f64,
    pub confidence: f64,
    pub gyro: TriadNoise,
    pub accel: TriadNoise,
}

/// One reported quantity: per axis value and interval (`None`: unbounded).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub value: [f64; 3],
    pub interval: [(f64, Option<f64>); 3],
}

impl Estimate {
    fn of(t: &TriadNoise, term: usize, scale: f64) -> Self {
        Self {
            value: t.coefficient(term).map(|v| v * scale),
            interval: t.intervals.map(|i| (i[term].0 * scale, i[term].1.is_finite().then_some(i[term].1 * scale))),
        }
    }

    /// Whether the interval of every axis contains `truth`.
    pub fn covers(&self, axis: usize, truth: f64) -> bool {
        let (lo, hi) = self.interval[axis];
        lo <= truth && hi.is_none_or(|h| truth <= h)
    }

    /// The record length (s) that would give a +-10 % interval on the worst
    /// axis, with the interval shrinking as 1/sqrt(length) from `record_s`;
    /// `None` when a term is not found or not bounded.
    pub fn record_for_10_percent_s(&self, record_s: f64) -> Option<f64> {
        let mut worst: f64 = 0.0;
        for a in 0..3 {
            let (lo, hi) = self.interval[a];
            let v = self.value[a];
            if !is_positive(v) {
                return None;
            }
            worst = worst.max((hi? - lo) / (2.0 * v));
        }
        Some(record_s * (worst / 0.10).powi(2))
    }

    /// The worst axis's interval half-width relative to its value.
    pub fn relative_half_width(&self) -> Option<f64> {
        let mut worst: f64 = 0.0;
        for a in 0..3 {
            let (lo, hi) = self.interval[a];
            if !is_positive(self.value[a]) {
                return None;
            }
            worst = worst.max((hi? - lo) / (2.0 * self.value[a]));
        }
        Some(worst)
    }
}

impl NoiseAnalysis {
    /// Gyro angle random walk, deg/sqrt(h) (N in deg/h sqrt(s) / 60).
    pub fn arw_deg_rth(&self) -> Estimate {
        Estimate::of(&self.gyro, 1, 1.0 / 60.0)
    }
    /// Accelerometer velocity random walk, ug/sqrt(Hz) (= ug sqrt(s)).
    pub fn vrw_ug_rthz(&self) -> Estimate {
        Estimate::of(&self.accel, 1, 1.0)
    }
    pub fn gyro_bias_instability_deg_h(&self) -> Estimate {
        Estimate::of(&self.gyro, 2, 1.0)
    }
    pub fn accel_bias_instability_ug(&self) -> Estimate {
        Estimate::of(&self.accel, 2, 1.0)
    }
    /// deg/h/sqrt(h) (K in deg/h/sqrt(s) times 60); `None`: record too short.
    pub fn gyro_rate_random_walk_deg_h_rth(&self) -> Option<Estimate> {
        self.gyro.rrw_fitted.then(|| Estimate::of(&self.gyro, 3, 60.0))
    }
    /// ug/sqrt(h); `None`: record too short.
    pub fn accel_rate_random_walk_ug_rth(&self) -> Option<Estimate> {
        self.accel.rrw_fitted.then(|| Estimate::of(&self.accel, 3, 60.0))
    }
    /// The white angle noise left after averaging, arcsec (deg/h s = arcsec).
    pub fn gyro_averaged_angle_noise_arcsec(&self) -> [f64; 3] {
        self.gyro.coefficient(0)
    }
    /// The bounded angle noise as recorded (vibration + quantisation), arcsec.
    pub fn gyro_bounded_angle_noise_arcsec(&self) -> [f64; 3] {
        self.gyro.plain_terms.map(|c| c.q2.sqrt())
    }

    /// The JSON of `station noise --json` (docs/noise.md).
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::json;
        let est = |e: &Estimate| {
            (json!(e.value), json!(e.interval.iter().map(|(lo, hi)| json!([lo, hi])).collect::<Vec<_>>()))
        };
        let mut m = serde_json::Map::new();
        m.insert("still_s".into(), json!(self.still_s));
        m.insert(
            "stretches".into(),
            json!(self.stretches.iter().map(|(t, l)| json!({"start_s": t, "length_s": l})).collect::<Vec<_>>()),
        );
        m.insert("short_still_s".into(), json!(self.short_still_s));
        m.insert("angle_average_s".into(), json!(self.window_s));
        m.insert("confidence".into(), json!(self.confidence));
        m.insert("longest_tau_s".into(), json!(self.gyro.max_tau_s));
        let mut record = serde_json::Map::new();
        for (key, e) in [
            ("arw_deg_rth", Some(self.arw_deg_rth())),
            ("vrw_ug_rthz", Some(self.vrw_ug_rthz())),
            ("gyro_bias_instability_deg_h", Some(self.gyro_bias_instability_deg_h())),
            ("accel_bias_instability_ug", Some(self.accel_bias_instability_ug())),
            ("gyro_rate_random_walk_deg_h_rth", self.gyro_rate_random_walk_deg_h_rth()),
            ("accel_rate_random_walk_ug_rth", self.accel_rate_random_walk_ug_rth()),
        ] {
            // A term the record is too short for is null, never a number.
            let (v, i) = e.as_ref().map_or((json!(null), json!(null)), est);
            m.insert(key.into(), v);
            m.insert(format!("{key}_interval"), i);
            record.insert(key.into(), json!(e.and_then(|e| e.record_for_10_percent_s(self.still_s))));
        }
        m.insert("gyro_averaged_angle_noise_arcsec".into(), json!(self.gyro_averaged_angle_noise_arcsec()));
        m.insert("gyro_bounded_angle_noise_arcsec".into(), json!(self.gyro_bounded_angle_noise_arcsec()));
        m.insert("record_for_10_percent_s".into(), serde_json::Value::Object(record));
        let curves = |t: &TriadNoise, unit: &str| {
            let c = |pts: &[Vec<AllanPoint>; 3]| {
                json!({
                    "tau_s": pts[0].iter().map(|p| p.tau_s).collect::<Vec<_>>(),
                    format!("adev_{unit}"): pts.iter().map(|a| a.iter().map(|p| p.avar.sqrt()).collect::<Vec<_>>()).collect::<Vec<_>>(),
                    "independent_clusters": pts[0].iter().map(|p| p.independent_clusters).collect::<Vec<_>>(),
                })
            };
            json!({"averaged": c(&t.averaged), "plain": c(&t.plain)})
        };
        m.insert("allan".into(), json!({"gyro": curves(&self.gyro, "deg_h"), "accel": curves(&self.accel, "ug")}));
        serde_json::Value::Object(m)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AnalyseError {
    #[error(transparent)]
    FrontEnd(#[from] crate::engine::frontend::FrontEndError),
    #[error(transparent)]
    Noise(#[from] NoiseError),
}

/// The whole chain over raw samples, one at a time: the engine front-end
/// (dither removed, stillness decided, gaps bridged exactly as for a
/// calibration; no stage-1 compensation: it is a fixed linear map on a
/// still record), then the still stretches and their analysis.
pub struct NoiseRecorder {
    front_end: crate::engine::frontend::FrontEnd,
    stretches: StillStretches,
    out: Vec<NavIncrement>,
}

impl NoiseRecorder {
    pub fn new(cfg: &crate::config::Config) -> Result<Self, AnalyseError> {
        Ok(Self {
            front_end: crate::engine::frontend::FrontEnd::new(&cfg.engine(), None)?,
            stretches: StillStretches::new(&cfg.noise),
            out: Vec::new(),
        })
    }

    pub fn push(&mut self, s: &station_drivers::imu::Sample) {
        self.front_end.push(s, &mut self.out);
        for inc in self.out.drain(..) {
            self.stretches.push(&inc);
        }
    }

    pub fn finish(mut self) -> Result<NoiseAnalysis, AnalyseError> {
        self.front_end.flush(&mut self.out);
        for inc in self.out.drain(..) {
            self.stretches.push(&inc);
        }
        Ok(self.stretches.finish()?)
    }
}

/// [`NoiseRecorder`] over a whole sequence of samples.
pub fn analyse_samples(
    cfg: &crate::config::Config,
    samples: impl IntoIterator<Item = station_drivers::imu::Sample>,
) -> Result<NoiseAnalysis, AnalyseError> {
    let mut r = NoiseRecorder::new(cfg)?;
    for s in samples {
        r.push(&s);
    }
    r.finish()
}
