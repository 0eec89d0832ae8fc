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

/// One pass of the engine over a stream of samples: the [`FrontEnd`]
/// (samples in, navigation increments out) and the [`EngineCore`] after it.
///
/// [`FrontEnd`]: frontend::FrontEnd
pub struct Engine {
    front: frontend::FrontEnd,
    incs: Vec<Inc>,
    samples: u64,
    core: EngineCore,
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
        let core = EngineCore::new(cfg, stage1, comp, pass, passes)?;
        Ok(Engine { front: frontend::FrontEnd::new(cfg, stage1)?, incs: Vec::with_capacity(64), samples: 0, core })
    }

    pub fn push(&mut self, sample: &Sample, events: &mut Vec<Event>) {
        self.samples += 1;
        self.incs.clear();
        self.front.push(sample, &mut self.incs);
        self.core.consume(self.samples, &self.incs, events);
    }

    /// The latest stillness verdict (the path executor waits for it).
    pub fn is_still(&self) -> bool {
        self.front.is_still()
    }

    /// The compensation (= estimate) in use now.
    pub fn params(&self) -> Params {
        self.core.nav.comp
    }

    /// End of data: flush the front-end and build this pass's result.
    pub fn finish(mut self, events: &mut Vec<Event>) -> Result<CalibrationResult, EngineError> {
        let (result, _) = self.finish_with_params(events)?;
        Ok(result)
    }

    fn finish_with_params(&mut self, events: &mut Vec<Event>) -> Result<(CalibrationResult, Params), EngineError> {
        self.incs.clear();
        self.front.flush(&mut self.incs);
        self.core.consume(self.samples, &self.incs, events);
        self.core.finish(FrontEndEnd { samples: self.samples, link: self.front.counters() })
    }
}

/// The engine after the front-end, for one pass: navigation increments in,
/// events out, the pass's result at the end. [`Engine`] feeds it in line; a
/// replay runs the front-end on the thread that decodes the capture
/// ([`run_front_end`]) and hands it [`FrontEndBlock`]s. The front-end does
/// not depend on the pass (its stage-1 compensation is fixed, the filter's
/// estimate is applied after it), so both give the same increments, and the
/// same result to the bit.
pub struct EngineCore {
    cfg: EngineConfig,
    nav: NavCore,
    pass: u32,
    passes: u32,
    stage1_applied: bool,
    next_progress_t_s: f64,
}

/// Increments from the front-end, each with the number of samples pushed
/// when it came out (for the engine's progress events); the last block of a
/// pass carries the front-end's end.
#[derive(Debug, Clone, Default)]
pub struct FrontEndBlock {
    pub increments: Vec<(u64, Inc)>,
    pub end: Option<FrontEndEnd>,
}

/// What the front-end saw over a whole pass.
#[derive(Debug, Clone, Copy, Default)]
pub struct FrontEndEnd {
    /// Samples pushed into it.
    pub samples: u64,
    pub link: frontend::FrontEndCounters,
}

/// `front` over `samples` in blocks of `block_samples` samples, each handed
/// to `send` (the flush's increments and the end in the last); it stops
/// early when `send` returns false (the consumer went away).
pub fn run_front_end(
    mut front: frontend::FrontEnd,
    samples: impl Iterator<Item = Sample>,
    block_samples: usize,
    send: &mut dyn FnMut(FrontEndBlock) -> bool,
) {
    let mut n = 0u64;
    let mut incs = Vec::with_capacity(64);
    let mut block = FrontEndBlock::default();
    for s in samples {
        n += 1;
        front.push(&s, &mut incs);
        block.increments.extend(incs.drain(..).map(|inc| (n, inc)));
        if n.is_multiple_of(block_samples as u64) && !send(std::mem::take(&mut block)) {
            return;
        }
    }
    front.flush(&mut incs);
    block.increments.extend(incs.drain(..).map(|inc| (n, inc)));
    block.end = Some(FrontEndEnd { samples: n, link: front.counters() });
    send(block);
}

impl EngineCore {
    pub fn new(
        cfg: &EngineConfig,
        stage1: Option<&AccelStage1Result>,
        comp: Params,
        pass: u32,
        passes: u32,
    ) -> Result<EngineCore, EngineError> {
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
        Ok(EngineCore {
            cfg: cfg.clone(),
            nav,
            pass,
            passes,
            stage1_applied: stage1.is_some(),
            next_progress_t_s: f64::NAN,
        })
    }

    /// Increments that came out of the front-end when it had taken `samples`.
    pub fn consume(&mut self, samples: u64, incs: &[Inc], events: &mut Vec<Event>) {
        for inc in incs {
            self.consume_one(samples, inc, events);
        }
    }

    pub fn consume_one(&mut self, samples: u64, inc: &Inc, events: &mut Vec<Event>) {
        self.nav.push(inc, events);
        if let Some((t_s, index)) = self.nav.take_boundary() {
            events.push(Event::StepBoundary { t_s, index });
        }
        if self.next_progress_t_s.is_nan() {
            self.next_progress_t_s = inc.t_s;
        }
        if inc.t_s >= self.next_progress_t_s {
            self.next_progress_t_s = inc.t_s + 1.0;
            events.push(Event::Progress { t_s: inc.t_s, samples, lost_samples: self.nav.lost_samples });
        }
        if self.nav.estimate_due {
            self.nav.estimate_due = false;
            if self.nav.is_aligned() {
                let estimate = Box::new(result_build::estimate(&self.cfg, &self.nav));
                events.push(Event::Estimate { t_s: inc.t_s, estimate });
            }
        }
    }

    /// End of data (every increment consumed, the flush's too): this pass's
    /// result and the compensation it estimated.
    pub fn finish(&mut self, end: FrontEndEnd) -> Result<(CalibrationResult, Params), EngineError> {
        if end.samples == 0 {
            return Err(EngineError::NoData);
        }
        if !self.nav.is_aligned() && self.nav.alignments == 0 {
            return Err(EngineError::NeverAligned(self.nav.increments as f64 / self.cfg.filter.nav_rate_hz));
        }
        self.nav.finish();
        let info = result_build::RunInfo {
            samples: end.samples,
            pass: self.pass,
            passes: self.passes,
            stage1_applied: self.stage1_applied,
            link: end.link,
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
    let mut buf = Vec::new();
    over_passes(passes, |pass, comp| {
        let mut engine = Engine::with_compensation(cfg, stage1, comp, pass, passes)?;
        let samples = open(pass).map_err(|e| EngineError::Source { pass, message: e.to_string() })?;
        for s in samples {
            engine.push(&s, &mut buf);
            for e in buf.drain(..) {
                events(pass, &e);
            }
        }
        let pass_result = engine.finish_with_params(&mut buf)?;
        for e in buf.drain(..) {
            events(pass, &e);
        }
        Ok(pass_result)
    })
}

/// Passes 1 to `passes`, each started from the compensation the one before
/// it estimated; the last one's result.
fn over_passes(
    passes: u32,
    mut run_pass: impl FnMut(u32, Params) -> Result<(CalibrationResult, Params), EngineError>,
) -> Result<CalibrationResult, EngineError> {
    let mut comp = Params::default();
    let mut result = None;
    for pass in 1..=passes {
        let (r, p) = run_pass(pass, comp)?;
        comp = p;
        result = Some(r);
    }
    result.ok_or(EngineError::NoData)
}

/// [`calibrate`] with the front-end run elsewhere: `open(pass)` returns the
/// pass's [`FrontEndBlock`]s (from [`run_front_end`], e.g. on the thread
/// that decodes the capture). A stream that stops before its end block is
/// a source error.
pub fn calibrate_increments<I, E, F>(
    cfg: &EngineConfig,
    stage1: Option<&AccelStage1Result>,
    passes: u32,
    mut open: F,
    events: &mut dyn FnMut(u32, &Event),
) -> Result<CalibrationResult, EngineError>
where
    F: FnMut(u32) -> Result<I, E>,
    I: Iterator<Item = FrontEndBlock>,
    E: std::fmt::Display,
{
    let passes = passes.max(1);
    let mut buf = Vec::new();
    over_passes(passes, |pass, comp| {
        let mut core = EngineCore::new(cfg, stage1, comp, pass, passes)?;
        let blocks = open(pass).map_err(|e| EngineError::Source { pass, message: e.to_string() })?;
        let mut end = None;
        for block in blocks {
            for (samples, inc) in &block.increments {
                core.consume_one(*samples, inc, &mut buf);
                for e in buf.drain(..) {
                    events(pass, &e);
                }
            }
            end = block.end;
        }
        let end = end.ok_or_else(|| EngineError::Source {
            pass,
            message: "the front-end's stream ended before the end of the data".into(),
        })?;
        core.finish(end)
    })
}
