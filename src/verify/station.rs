//! What `station run --stage verify` stores with its run (docs/verify.md,
//! "On the station"): the verification of the newest stage-2 compensation
//! on a static capture recorded on the station, with the same capture
//! navigated without the compensation beside it, and the noise the capture
//! shows. It lives in the verify run's result, `run.verification`
//! ([`RESULT_KEY`]); the certificate of the verified stage-2 run shows it.

use serde::{Deserialize, Serialize};

use super::verifier::Verification;
use crate::noise::dwell::RunNoise;
use crate::result::CalibrationResult;

pub const RUN_VERIFY_SCHEMA: &str = "station.run_verify/1";
/// The key of the verify run's result (`run.verification`).
pub const RESULT_KEY: &str = "verification";
/// The stage name of a verify run in the store (`stage` column) and the result.
pub const STAGE: &str = "verify";

/// The stage-2 calibration that was verified.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerifiedCalibration {
    /// Its run id in the store.
    pub run: i64,
    /// The station that made it.
    pub station: String,
    /// When it started and ended (RFC 3339 UTC).
    pub started: String,
    pub ended: Option<String>,
    /// The stage-1 record applied under it (its `run.stage1_applied`), when one was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage1: Option<serde_json::Value>,
}

/// The verification a verify run stores (`station.run_verify/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunVerification {
    pub schema: String,
    pub verified: VerifiedCalibration,
    /// Length of the recorded static capture, s (`verify.duration_s` asked for it).
    pub recorded_s: f64,
    /// With the stage-2 compensation (and the stage-1 record under it).
    pub with_comp: Verification,
    /// The same capture, raw outputs.
    pub without_comp: Verification,
    /// ARW and VRW of the capture's still stretches (`station noise`'s
    /// estimator over the front-end), or why there is none.
    pub noise: RunNoise,
}

impl RunVerification {
    /// A verify run's verification, from its result.
    pub fn of_result(r: &CalibrationResult) -> Option<Self> {
        r.run.get(RESULT_KEY).and_then(|v| serde_json::from_value(v.clone()).ok())
    }

    /// The acceptance rule: the drift with the compensation does not exceed
    /// the prediction's upper 97.5 % bound (from the compensation's sigmas).
    /// A drift below the lower 2.5 % bound passes too: the unit navigates
    /// better than its sigmas promise (they are pessimistic).
    pub fn passed(&self) -> bool {
        match &self.with_comp.prediction {
            Some(p) => self.with_comp.metrics.drift_nmi_h <= p.drift_nmi_h_interval[1],
            None => false,
        }
    }

    /// Without the compensation over with it: how much the compensation helps.
    pub fn improvement(&self) -> f64 {
        self.without_comp.metrics.drift_nmi_h / self.with_comp.metrics.drift_nmi_h
    }

    /// One sentence: the rule and the verdict.
    pub fn rule_text(&self) -> String {
        let m = &self.with_comp.metrics;
        match &self.with_comp.prediction {
            Some(p) => {
                let [lo, hi] = p.drift_nmi_h_interval;
                let verdict = if !self.passed() {
                    "FAIL: the unit drifts more than its sigmas allow; the compensation or its sigmas do not describe it now"
                } else if m.drift_nmi_h < lo {
                    "PASS (below the 2.5 % bound: the sigmas are pessimistic)"
                } else {
                    "PASS"
                };
                format!(
                    "Rule: PASS when the drift with the compensation ({:.3} nmi/h) does not exceed the 97.5 % bound \
                     of the drift predicted from the compensation's sigmas ({:.3} nmi/h; median {:.3}, 95 % from {:.3} \
                     to {hi:.3}). {verdict}.",
                    m.drift_nmi_h, hi, p.drift_nmi_h_median, lo
                )
            }
            None => "no prediction: the verification carries no compensation".into(),
        }
    }
}

/// A stored verification as the certificate shows it: the verify run's id
/// and when it ended, and what it measured.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredVerification {
    pub run: i64,
    pub ended: Option<String>,
    pub verification: RunVerification,
}

/// The newest completed verification of stage-2 run `verified_run` of
/// `serial` in `store`, if any.
pub fn newest_for<S: crate::store::RunHistory + ?Sized>(
    store: &S,
    serial: &str,
    verified_run: i64,
) -> Result<Option<StoredVerification>, crate::store::StoreError> {
    // Newest first.
    for s in store.list()?.into_iter().filter(|s| s.serial_number == serial && s.stage == STAGE) {
        if s.status != "completed" {
            continue;
        }
        let rec = store.get(s.id)?;
        let Some(result) = rec.result.and_then(|v| serde_json::from_value::<CalibrationResult>(v).ok()) else {
            continue;
        };
        match RunVerification::of_result(&result) {
            Some(v) if v.verified.run == verified_run => {
                return Ok(Some(StoredVerification { run: s.id, ended: s.ended.clone(), verification: v }))
            }
            _ => {}
        }
    }
    Ok(None)
}
