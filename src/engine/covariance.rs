//! The filter's covariance over increments the caller makes up (the path
//! module's prediction from a path's ideal motion, `station path check`):
//! the same [`NavCore`] as on real data, with the configured noise and no
//! data of its own.

use super::config::EngineConfig;
use super::event::{EngineError, Event};
use super::filter::model::Cov;
use super::filter::model::Params;
use super::nav::{Inc, NavCore};
use super::result_build::{self, ObservabilityRow, RunInfo};
use crate::result::CalibrationResult;

/// What a path is predicted to give.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Zero estimates with the predicted 1-sigma, and the `run` block
    /// (observability per step).
    pub result: CalibrationResult,
    pub observability: Vec<ObservabilityRow>,
    /// Nominal duration of the path's motion, s.
    pub duration_s: f64,
    pub steps_found: usize,
    /// The final covariance (SI, state order of `filter::model`).
    pub covariance: Cov,
}

/// One covariance pass: push ideal increments, then [`finish`](Self::finish).
pub struct CovariancePass {
    cfg: EngineConfig,
    nav: NavCore,
    events: Vec<Event>,
}

impl CovariancePass {
    pub fn new(cfg: &EngineConfig) -> Result<Self, EngineError> {
        let issues = cfg.check();
        if !issues.is_empty() {
            return Err(EngineError::Config(issues));
        }
        Ok(Self { cfg: cfg.clone(), nav: NavCore::new(cfg, Params::default()), events: Vec::new() })
    }

    pub fn push(&mut self, inc: &Inc) {
        self.nav.push(inc, &mut self.events);
        self.events.clear();
    }

    /// The predicted result of the increments pushed, which lasted `motion_s`.
    pub fn finish(mut self, motion_s: f64) -> Result<Prediction, EngineError> {
        if self.nav.alignments == 0 {
            return Err(EngineError::NeverAligned(motion_s));
        }
        self.nav.finish();
        let info = RunInfo { samples: 0, pass: 1, passes: 1, stage1_applied: false, link: Default::default() };
        let mut result = result_build::final_result(&self.cfg, &self.nav, &info);
        result.run.insert("prediction".into(), serde_json::json!(true));
        let observability = result_build::observability(&self.cfg, &self.nav);
        Ok(Prediction {
            result,
            observability,
            duration_s: motion_s,
            steps_found: self.nav.steps.len(),
            covariance: self.nav.kf.p,
        })
    }
}
