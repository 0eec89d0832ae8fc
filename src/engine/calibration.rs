//! One calibration: the [`Engine`] (samples in, events out, a result at the
//! end), [`calibrate`] over passes, and the stage-1 record's consider
//! variances.

use station_drivers::imu::Sample;

use super::config::{EngineConfig, FilterModel};
use super::event::{EngineError, Event};
use super::filter::model::{ConsiderVec, Params, CONSIDER_NAMES, NC};
use super::nav::{Inc, NavCore};
use super::{frontend, result_build, units};
use crate::result::{AccelStage1Result, CalibrationResult};

/// The 1-sigma of the applied stage-1 record's accelerometer scale factor
/// (ppm) and misalignment (arcsec), in the order of
/// [`CONSIDER_NAMES`]: the consider parameters of stage 2.
pub fn stage1_consider_sigmas(r: &AccelStage1Result) -> [f64; NC] {
    let m = r.misalignment_sigma_arcsec.to_array();
    let s = &r.scale_factor_sigma_ppm;
    [s[0], s[1], s[2], m[0], m[1], m[2], m[3], m[4], m[5]]
}

/// The consider variances (SI) of a stage-1 record, checked.
fn stage1_consider_var(r: &AccelStage1Result) -> Result<ConsiderVec, EngineError> {
    let sig = stage1_consider_sigmas(r);
    let mut v = ConsiderVec::zeros();
    for j in 0..NC {
        if !(sig[j].is_finite() && sig[j] >= 0.0) {
            return Err(EngineError::Stage1Sigma(CONSIDER_NAMES[j], sig[j]));
        }
        let unit = if j < 3 { units::PPM } else { units::ARCSEC };
        v[j] = (sig[j] * unit).powi(2);
    }
    Ok(v)
}

/// A stage-1 record's variances (consider order) as the extended model's
/// accelerometer prior: scale factor as is; the six misalignments onto the
/// lower-triangular three. Stage 1 fits all six against the table; the
/// part `Ma_xy, Ma_xz, Ma_yz` with its mirror is a rotation of the triad,
/// which the accelerometers' own frame takes up, so to first order
/// `Ma_yx' = Ma_yx + Ma_xy`, `Ma_zx' = Ma_zx + Ma_xz`, `Ma_zy' = Ma_zy + Ma_yz`
/// (docs/method.md section 5): the variances add.
pub fn stage1_to_extended_var(v: &ConsiderVec) -> ([f64; 3], [f64; 3]) {
    ([v[0], v[1], v[2]], [v[5] + v[3], v[7] + v[4], v[8] + v[6]])
}

/// `paper21` without a stage-1 record: the data sheet's accelerometer
/// scale-factor and (lower-triangular) misalignment uncertainty as consider
/// variances (SI), or `None` when the data sheet claims none.
pub fn data_sheet_consider_var(cfg: &EngineConfig) -> Option<ConsiderVec> {
    let sf = (cfg.imu.accel_scale_factor_sigma_ppm * units::PPM).powi(2);
    let ma = (cfg.imu.accel_misalignment_sigma_arcsec * units::ARCSEC).powi(2);
    if sf == 0.0 && ma == 0.0 {
        return None;
    }
    // Order of CONSIDER_NAMES: dka x y z, Ma xy xz yx yz zx zy; the upper
    // three are zero in the accelerometers' own frame.
    Some(ConsiderVec::from_column_slice(&[sf, sf, sf, 0.0, 0.0, ma, 0.0, ma, ma]))
}

/// One pass of the engine over a stream of samples.
pub struct Engine {
    cfg: EngineConfig,
    front: frontend::FrontEnd,
    incs: Vec<Inc>,
    nav: NavCore,
    samples: u64,
    pass: u32,
    passes: u32,
    stage1_applied: bool,
    still: bool,
    next_progress_t_s: f64,
}

impl Engine {
    pub fn new(cfg: &EngineConfig, stage1: Option<&AccelStage1Result>) -> Result<Engine, EngineError> {
        Self::with_compensation(cfg, stage1, Params::default(), 1, 1)
    }

    /// A pass that starts from a known compensation (the previous pass's
    /// estimate): pass `pass` of `passes`.
    pub fn with_compensation(
        cfg: &EngineConfig,
        stage1: Option<&AccelStage1Result>,
        comp: Params,
        pass: u32,
        passes: u32,
    ) -> Result<Engine, EngineError> {
        let issues = cfg.check();
        if !issues.is_empty() {
            return Err(EngineError::Config(issues));
        }
        let mut nav = NavCore::new(cfg, comp);
        match (stage1, cfg.filter.model) {
            (Some(r), FilterModel::Paper21) => nav.enable_consider(stage1_consider_var(r)?),
            (Some(r), FilterModel::Extended) => {
                let (ka, ma) = stage1_to_extended_var(&stage1_consider_var(r)?);
                nav.start_accel_from_stage1(ka, ma);
            }
            (None, FilterModel::Paper21) => {
                if let Some(v) = data_sheet_consider_var(cfg) {
                    nav.enable_consider(v);
                    nav.consider_from_data_sheet = true;
                }
            }
            (None, FilterModel::Extended) => {}
        }
        Ok(Engine {
            cfg: cfg.clone(),
            front: frontend::FrontEnd::new(cfg, stage1)?,
            incs: Vec::with_capacity(64),
            nav,
            samples: 0,
            pass,
            passes,
            stage1_applied: stage1.is_some(),
            still: false,
            next_progress_t_s: f64::NAN,
        })
    }

    pub fn push(&mut self, sample: &Sample, events: &mut Vec<Event>) {
        self.samples += 1;
        self.incs.clear();
        self.front.push(sample, &mut self.incs);
        let incs = std::mem::take(&mut self.incs);
        self.consume(&incs, events);
        self.incs = incs;
    }

    fn consume(&mut self, incs: &[Inc], events: &mut Vec<Event>) {
        for inc in incs {
            self.still = inc.still;
            self.nav.push(inc, events);
            if let Some((t_s, index)) = self.nav.take_boundary() {
                events.push(Event::StepBoundary { t_s, index });
            }
            if self.next_progress_t_s.is_nan() {
                self.next_progress_t_s = inc.t_s;
            }
            if inc.t_s >= self.next_progress_t_s {
                self.next_progress_t_s = inc.t_s + 1.0;
                events.push(Event::Progress {
                    t_s: inc.t_s,
                    samples: self.samples,
                    lost_samples: self.nav.lost_samples,
                });
            }
            if self.nav.estimate_due {
                self.nav.estimate_due = false;
                if self.nav.is_aligned() {
                    let estimate = Box::new(result_build::estimate(&self.cfg, &self.nav));
                    events.push(Event::Estimate { t_s: inc.t_s, estimate });
                }
            }
        }
    }

    /// The latest stillness verdict (the path executor waits for it).
    pub fn is_still(&self) -> bool {
        self.front.is_still()
    }

    /// The compensation (= estimate) in use now.
    pub fn params(&self) -> Params {
        self.nav.comp
    }

    /// End of data: flush the front-end and build this pass's result.
    pub fn finish(mut self, events: &mut Vec<Event>) -> Result<CalibrationResult, EngineError> {
        let (result, _) = self.finish_with_params(events)?;
        Ok(result)
    }

    fn finish_with_params(&mut self, events: &mut Vec<Event>) -> Result<(CalibrationResult, Params), EngineError> {
        let mut incs = Vec::new();
        self.front.flush(&mut incs);
        self.consume(&incs, events);
        if self.samples == 0 {
            return Err(EngineError::NoData);
        }
        if !self.nav.is_aligned() && self.nav.alignments == 0 {
            return Err(EngineError::NeverAligned(self.nav.increments as f64 / self.cfg.filter.nav_rate_hz));
        }
        self.nav.finish();
        let info = result_build::RunInfo {
            samples: self.samples,
            pass: self.pass,
            passes: self.passes,
            stage1_applied: self.stage1_applied,
            link: self.front.counters(),
        };
        Ok((result_build::final_result(&self.cfg, &self.nav, &info), self.nav.comp))
    }
}

/// The multi-pass calibration over a recorded capture: pass n+1 re-reads the
/// samples with pass n's estimates applied as compensation (the filter is
/// linear about its estimates; iterating removes the linearisation error).
/// `open(pass)` returns a fresh iterator over the samples each time.
pub fn calibrate<I, E, F>(
    cfg: &EngineConfig,
    stage1: Option<&AccelStage1Result>,
    passes: u32,
    mut open: F,
    events: &mut dyn FnMut(u32, &Event),
) -> Result<CalibrationResult, EngineError>
where
    F: FnMut(u32) -> Result<I, E>,
    I: Iterator<Item = Sample>,
    E: std::fmt::Display,
{
    let passes = passes.max(1);
    let mut comp = Params::default();
    let mut result = None;
    let mut buf = Vec::new();
    for pass in 1..=passes {
        let mut engine = Engine::with_compensation(cfg, stage1, comp, pass, passes)?;
        let samples = open(pass).map_err(|e| EngineError::Source { pass, message: e.to_string() })?;
        for s in samples {
            engine.push(&s, &mut buf);
            for e in buf.drain(..) {
                events(pass, &e);
            }
        }
        let (r, p) = engine.finish_with_params(&mut buf)?;
        for e in buf.drain(..) {
            events(pass, &e);
        }
        comp = p;
        result = Some(r);
    }
    result.ok_or(EngineError::NoData)
}
