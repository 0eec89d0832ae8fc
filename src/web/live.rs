//! The live run as the page sees it: the convergence history of the run in
//! progress (the certificate's series, recorded by the same
//! [`ConvergenceRecorder`]) kept for pages that open mid-run, and the
//! compact estimate point pushed to open pages.

use std::sync::{Arc, Mutex};

use serde::Serialize;
use tokio::sync::broadcast::error::RecvError;
use tokio_util::sync::CancellationToken;

use crate::control::{Estimate, Hub, Message};
use crate::report::params::parameters;
use crate::report::{Convergence, ConvergenceRecorder};

/// One parameter of an estimate, in the result file's units.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamPoint {
    /// `gyro.bias.x`, as in the convergence history.
    pub id: String,
    pub symbol: String,
    pub unit: String,
    pub value: Option<f64>,
    pub sigma: Option<f64>,
}

/// An estimate for the page: IMU time since the run's first estimate and
/// every parameter with its 1-sigma.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimatePoint {
    pub run: i64,
    pub t_s: f64,
    pub params: Vec<ParamPoint>,
}

#[derive(Default)]
struct LiveRun {
    run: Option<i64>,
    recorder: ConvergenceRecorder,
    t0_s: Option<f64>,
    last_t_s: Option<f64>,
    step: Option<usize>,
}

/// The run in progress (or the last one), fed from the hub.
#[derive(Default)]
pub struct Live {
    run: Mutex<LiveRun>,
}

impl Live {
    /// Follow `hub` until `cancel`.
    pub fn follow(hub: &Hub, cancel: CancellationToken) -> Arc<Self> {
        let live = Arc::new(Self::default());
        let mut rx = hub.subscribe();
        let me = live.clone();
        tokio::spawn(async move {
            loop {
                let msg = tokio::select! {
                    _ = cancel.cancelled() => return,
                    m = rx.recv() => m,
                };
                match msg {
                    Ok(m) => me.observe(&m),
                    // A burst the recorder missed leaves a gap in the plot, nothing worse.
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => return,
                }
            }
        });
        live
    }

    pub fn observe(&self, msg: &Message) {
        let mut r = self.run.lock().unwrap_or_else(|e| e.into_inner());
        match msg {
            Message::Estimate(e) => {
                if r.run != Some(e.run) {
                    *r = LiveRun { run: Some(e.run), ..Default::default() };
                }
                r.recorder.observe_estimate(e.t_s, &e.estimate);
                r.t0_s.get_or_insert(e.t_s);
                r.last_t_s = Some(e.t_s);
            }
            // Step marks at the estimate time the page saw the step begin.
            Message::Progress(p) if r.run == Some(p.run) && r.step != Some(p.step) => {
                r.step = Some(p.step);
                if let Some(t) = r.last_t_s {
                    r.recorder.observe_step(t, p.step);
                }
            }
            _ => {}
        }
    }

    /// The history of the current run so far (`None` before its first estimate).
    pub fn history(&self) -> Option<(i64, Convergence)> {
        let r = self.run.lock().unwrap_or_else(|e| e.into_inner());
        r.run.map(|run| (run, r.recorder.history()))
    }

    /// `e` as the page plots it.
    pub fn point(&self, e: &Estimate) -> EstimatePoint {
        let t0 = {
            let r = self.run.lock().unwrap_or_else(|e| e.into_inner());
            if r.run == Some(e.run) {
                r.t0_s
            } else {
                None
            }
        };
        let finite = |x: f64| x.is_finite().then_some(x);
        EstimatePoint {
            run: e.run,
            t_s: e.t_s - t0.unwrap_or(e.t_s),
            params: parameters(&e.estimate)
                .iter()
                .map(|p| ParamPoint {
                    id: p.id(),
                    symbol: p.symbol(),
                    unit: p.unit.to_string(),
                    value: finite(p.value),
                    sigma: finite(p.sigma),
                })
                .collect(),
        }
    }
}
