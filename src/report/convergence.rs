//! The convergence history of a run: each parameter's estimate and 1-sigma
//! over IMU time, the step boundaries and the velocity residuals, downsampled
//! to a bounded number of points, stored in the result as `run.convergence`
//! so that a result file alone is enough for the report.
//!
//! Memory is bounded whatever the run length: a series keeps every
//! `stride`-th point and, when it grows past its limit, drops every other
//! point and doubles the stride. The newest point is always kept as well, so
//! the history ends at the final estimate. Deterministic: the same events give
//! the same history.

use serde::{Deserialize, Serialize};

use crate::engine::Event;
use crate::result::CalibrationResult;

use super::params::parameters;

pub const CONVERGENCE_SCHEMA: &str = "station.convergence/1";
/// The key under the result's `run` map.
pub const RUN_KEY: &str = "convergence";
pub use crate::result::RESIDUAL_KEY;
/// Default number of points kept per series (at most this plus one).
pub const DEFAULT_MAX_POINTS: usize = 600;

/// A time series with stride-doubling decimation.
#[derive(Debug, Clone)]
struct Series<T> {
    max_points: usize,
    stride: u64,
    seen: u64,
    points: Vec<(f64, T)>,
    /// The newest point when it was not kept by the stride.
    tail: Option<(f64, T)>,
}

impl<T: Clone> Series<T> {
    fn new(max_points: usize) -> Self {
        Self { max_points: max_points.max(2), stride: 1, seen: 0, points: Vec::new(), tail: None }
    }

    fn push(&mut self, t_s: f64, v: T) {
        if self.seen.is_multiple_of(self.stride) {
            self.points.push((t_s, v));
            self.tail = None;
            if self.points.len() > self.max_points {
                let mut i = 0;
                self.points.retain(|_| {
                    i += 1;
                    (i - 1) % 2 == 0
                });
                self.stride *= 2;
            }
        } else {
            self.tail = Some((t_s, v));
        }
        self.seen += 1;
    }

    fn all(&self) -> impl Iterator<Item = &(f64, T)> {
        self.points.iter().chain(self.tail.iter())
    }
}

/// Consumes the engine's events and keeps the history.
#[derive(Debug, Clone)]
pub struct ConvergenceRecorder {
    t0_s: Option<f64>,
    /// Parameter ids and units, fixed by the first estimate.
    ids: Vec<(String, String)>,
    estimates: Series<Vec<(f64, f64)>>,
    steps: Vec<StepMark>,
    residuals: Series<[f64; 3]>,
}

impl Default for ConvergenceRecorder {
    fn default() -> Self {
        Self::new(DEFAULT_MAX_POINTS)
    }
}

impl ConvergenceRecorder {
    pub fn new(max_points: usize) -> Self {
        Self {
            t0_s: None,
            ids: Vec::new(),
            estimates: Series::new(max_points),
            steps: Vec::new(),
            residuals: Series::new(max_points),
        }
    }

    fn seen_time(&mut self, t_s: f64) {
        if self.t0_s.is_none() && t_s.is_finite() {
            self.t0_s = Some(t_s);
        }
    }

    /// Feed every engine event of the pass being recorded (the last pass of
    /// a multi-pass replay), then [`Self::write_into`] the final result.
    pub fn observe(&mut self, event: &Event) {
        match event {
            Event::Estimate { t_s, estimate } => {
                self.observe_estimate(*t_s, estimate);
                if let Some(v) = estimate.run.get(RESIDUAL_KEY).and_then(|v| v.as_array()) {
                    let v: Vec<f64> = v.iter().filter_map(|x| x.as_f64()).collect();
                    if let [e, n, u] = v[..] {
                        self.observe_residual(*t_s, [e, n, u]);
                    }
                }
            }
            Event::StepBoundary { t_s, index } => self.observe_step(*t_s, *index),
            Event::Stillness { t_s, .. }
            | Event::Aligned { t_s, .. }
            | Event::Progress { t_s, .. }
            | Event::Warning { t_s, .. } => self.observe_time(*t_s),
            #[allow(unreachable_patterns)]
            _ => {}
        }
    }

    /// Any event's time: the history's time origin is the first one seen.
    pub fn observe_time(&mut self, t_s: f64) {
        self.seen_time(t_s);
    }

    /// An estimate with its 1-sigma (the engine's `Event::Estimate`).
    pub fn observe_estimate(&mut self, t_s: f64, estimate: &CalibrationResult) {
        self.seen_time(t_s);
        let params = parameters(estimate);
        if self.ids.is_empty() {
            self.ids = params.iter().map(|p| (p.id(), p.unit.to_string())).collect();
        }
        let row = self
            .ids
            .iter()
            .map(|(id, _)| {
                params.iter().find(|p| &p.id() == id).map(|p| (p.value, p.sigma)).unwrap_or((f64::NAN, f64::NAN))
            })
            .collect();
        self.estimates.push(t_s, row);
    }

    /// The start of path step `index` (the engine's `Event::StepBoundary`).
    pub fn observe_step(&mut self, t_s: f64, index: usize) {
        self.seen_time(t_s);
        // One mark per step boundary; a path has tens of steps, but a
        // misbehaving source must not grow this without bound.
        if self.steps.len() < 10_000 {
            self.steps.push(StepMark { index, t_s });
        }
    }

    /// A zero-velocity residual (ENU velocity error, m/s) while still.
    pub fn observe_residual(&mut self, t_s: f64, velocity_m_s: [f64; 3]) {
        self.seen_time(t_s);
        self.residuals.push(t_s, velocity_m_s);
    }

    /// The history so far.
    pub fn history(&self) -> Convergence {
        let t: Vec<f64> = self.estimates.all().map(|(t, _)| *t).collect();
        let parameters = self
            .ids
            .iter()
            .enumerate()
            .map(|(i, (id, unit))| ParamHistory {
                id: id.clone(),
                unit: unit.clone(),
                value: self.estimates.all().map(|(_, r)| finite(r[i].0)).collect(),
                sigma: self.estimates.all().map(|(_, r)| finite(r[i].1)).collect(),
            })
            .collect();
        let res: Vec<&(f64, [f64; 3])> = self.residuals.all().collect();
        Convergence {
            schema: CONVERGENCE_SCHEMA.to_string(),
            t0_s: self.t0_s.unwrap_or(0.0),
            t_s: t,
            parameters,
            steps: self.steps.clone(),
            velocity_residuals: if res.is_empty() {
                None
            } else {
                Some(Residuals {
                    t_s: res.iter().map(|(t, _)| *t).collect(),
                    e_m_s: res.iter().map(|(_, v)| finite(v[0])).collect(),
                    n_m_s: res.iter().map(|(_, v)| finite(v[1])).collect(),
                    u_m_s: res.iter().map(|(_, v)| finite(v[2])).collect(),
                })
            },
        }
    }

    /// Store the history in `result.run.convergence`. The CLIs call this
    /// on the final result, after the last event of the last pass.
    pub fn write_into(&self, result: &mut CalibrationResult) {
        let v = serde_json::to_value(self.history()).unwrap_or(serde_json::Value::Null);
        result.run.insert(RUN_KEY.to_string(), v);
    }
}

/// A calibration's passes with the convergence history of the last pass
/// recorded into the result's `run.convergence` and the run's noise into
/// `run.noise`. `run` runs the passes, handing every event to the sink it
/// is given (`events` still sees every event of every pass); `noise` is
/// called once they are done: with `filter.noise = "datasheet"` the noise
/// is only recorded, so it can be measured beside the passes (on another
/// thread, from a stream of its own: `crate::replay::stage2`).
pub fn with_noise(
    passes: u32,
    run: impl FnOnce(&mut dyn FnMut(u32, &Event)) -> Result<CalibrationResult, crate::engine::EngineError>,
    events: &mut dyn FnMut(u32, &Event),
    noise: impl FnOnce() -> crate::noise::dwell::RunNoise,
) -> Result<CalibrationResult, crate::engine::EngineError> {
    let last = passes.max(1);
    let mut rec = ConvergenceRecorder::default();
    let mut result = run(&mut |pass, e| {
        if pass == last {
            rec.observe(e);
        }
        events(pass, e);
    })?;
    rec.write_into(&mut result);
    result.run.insert("noise".into(), serde_json::to_value(noise()).unwrap_or_default());
    Ok(result)
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMark {
    pub index: usize,
    pub t_s: f64,
}

/// One parameter's history; `null` where the estimate had no number
/// (unobservable so far).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamHistory {
    /// `gyro.bias.x` etc. (see [`super::params::Param::id`]).
    pub id: String,
    pub unit: String,
    pub value: Vec<Option<f64>>,
    pub sigma: Vec<Option<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Residuals {
    pub t_s: Vec<f64>,
    pub e_m_s: Vec<Option<f64>>,
    pub n_m_s: Vec<Option<f64>>,
    pub u_m_s: Vec<Option<f64>>,
}

/// `run.convergence` in the result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Convergence {
    pub schema: String,
    /// IMU time of the first event seen: plots count time from here.
    pub t0_s: f64,
    /// IMU time of each estimate, s.
    pub t_s: Vec<f64>,
    pub parameters: Vec<ParamHistory>,
    pub steps: Vec<StepMark>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_residuals: Option<Residuals>,
}

impl Convergence {
    /// The history stored in a result, if any. A malformed one is an error
    /// naming the problem (the file came from outside).
    pub fn from_result(r: &CalibrationResult) -> Result<Option<Self>, serde_json::Error> {
        match r.run.get(RUN_KEY) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(v) => serde_json::from_value(v.clone()).map(Some),
        }
    }

    pub fn param(&self, id: &str) -> Option<&ParamHistory> {
        self.parameters.iter().find(|p| p.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_stays_bounded_and_keeps_first_and_last() {
        let mut s = Series::new(10);
        for i in 0..1000u32 {
            s.push(i as f64, i);
        }
        let pts: Vec<_> = s.all().cloned().collect();
        assert!(pts.len() <= 11, "{}", pts.len());
        assert!(pts.len() >= 5, "{}", pts.len());
        assert_eq!(pts.first().unwrap().1, 0);
        assert_eq!(pts.last().unwrap().1, 999);
        // Evenly spaced apart from the tail.
        let d: Vec<u32> = s.points.windows(2).map(|w| w[1].1 - w[0].1).collect();
        assert!(d.iter().all(|x| *x == d[0]), "{d:?}");
    }
}
