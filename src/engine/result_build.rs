//! The result file (docs/icd.md section 5) from the filter: estimates, 1-sigma from
//! `P` (plus, with a stage-1 record applied, that record's own uncertainty:
//! `P + S Var_c S^T`, see `filter::kalman::Consider`), and the `run` block
//! (observability per step, lost samples, degraded steps, passes, and
//! `stage1_consider`: which part of each sigma came from stage 1).

use serde_json::{json, Map, Value};

use super::config::{EngineConfig, FilterModel};
use super::filter::model::{StateVec, ARM, CONSIDER_NAMES, DK, EPS, KA, MA, MIS, NABLA, NN, PHI, STATE_NAMES, TAU};
use super::nav::NavCore;
use super::units::*;
use crate::result::{
    AccelExtended, AccelResult, CalibrationResult, GyroResult, LeverArms, LowerMisalignment, Misalignment, UnitIdent,
};

pub struct RunInfo {
    pub samples: u64,
    pub pass: u32,
    pub passes: u32,
    pub stage1_applied: bool,
    pub link: super::frontend::FrontEndCounters,
}

/// Result-unit factor of a state (value in SI divided by this = result unit).
fn unit_of(i: usize) -> (f64, &'static str) {
    if (NABLA.start..NABLA.end()).contains(&i) {
        (1.0, "m/s^2")
    } else if (EPS.start..EPS.end()).contains(&i) {
        (DEG_H, "deg/h")
    } else if (DK.start..DK.end()).contains(&i) {
        (PPM, "ppm")
    } else if (MIS.start..MIS.end()).contains(&i) {
        (ARCSEC, "arcsec")
    } else if (KA.start..KA.end()).contains(&i) {
        (PPM, "ppm")
    } else if (MA.start..MA.end()).contains(&i) {
        (ARCSEC, "arcsec")
    } else if (ARM.start..ARM.end()).contains(&i) {
        (1.0, "m")
    } else if i == TAU.start {
        (1.0, "s")
    } else if i < 3 {
        (1.0, "m/s")
    } else {
        (ARCSEC, "arcsec")
    }
}

/// One line of the observability table.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservabilityRow {
    pub state: &'static str,
    pub unit: &'static str,
    /// The `[filter]` prior (not a stage-1 record's sigma the extended
    /// model started from).
    pub prior_sigma: f64,
    pub sigma: f64,
    pub observable: bool,
    /// Variance reduction achieved by each step, percent of the variance at the step's start.
    pub reduction_pct: Vec<f64>,
}

/// Per parameter state: prior and final sigma (the result's, stage-1 part
/// included), the verdict, and what each step did (the filter's own
/// variance: what the path measured).
pub fn observability(cfg: &EngineConfig, nav: &NavCore) -> Vec<ObservabilityRow> {
    // The [filter] priors: a state started from a stage-1 record's sigma
    // (extended model) was measured, by stage 1.
    let prior = nav.config_prior_var();
    let var = nav.total_var();
    (NN..nav.active_states().end)
        .map(|i| {
            let (u, unit) = unit_of(i);
            let prior_sigma = prior[i].sqrt() / u;
            let sigma = var[i].max(0.0).sqrt() / u;
            let reduction_pct = nav
                .steps
                .iter()
                .map(|s| 100.0 * (1.0 - s.var_end[i] / s.var_start[i].max(f64::MIN_POSITIVE)))
                .collect();
            ObservabilityRow {
                state: STATE_NAMES[i],
                unit,
                prior_sigma,
                sigma,
                observable: sigma <= cfg.filter.unobservable_sigma_ratio * prior_sigma,
                reduction_pct,
            }
        })
        .collect()
}

/// Estimates and sigmas; a state that `observable` says no to gets NaN
/// (written as `null` in JSON): it is not a number the path measured.
fn blocks(nav: &NavCore, observable: Option<&[bool]>) -> (GyroResult, AccelResult) {
    let p = nav.comp;
    let var: StateVec = nav.total_var();
    let sig = |i: usize| var[i].max(0.0).sqrt();
    let ok = |i: usize| observable.is_none_or(|o| o[i - NN]);
    let val = |i: usize, v: f64| if ok(i) { v } else { f64::NAN };
    let mut g = GyroResult::default();
    let mut a = AccelResult::default();
    for k in 0..3 {
        g.bias_deg_h[k] = val(EPS.start + k, p.eps_rad_s[k] / DEG_H);
        g.bias_sigma_deg_h[k] = sig(EPS.start + k) / DEG_H;
        g.scale_factor_ppm[k] = val(DK.start + k, p.dk[k] / PPM);
        g.scale_factor_sigma_ppm[k] = sig(DK.start + k) / PPM;
        a.bias_m_s2[k] = val(NABLA.start + k, p.nabla_m_s2[k]);
        a.bias_sigma_m_s2[k] = sig(NABLA.start + k);
    }
    let mut m = [0.0; 6];
    let mut ms = [0.0; 6];
    for k in 0..6 {
        m[k] = val(MIS.start + k, p.mis[k] / ARCSEC);
        ms[k] = sig(MIS.start + k) / ARCSEC;
    }
    g.misalignment_arcsec = Misalignment::from_array(m);
    g.misalignment_sigma_arcsec = Misalignment::from_array(ms);
    if nav.model() == FilterModel::Extended {
        let v3 = |r: usize, x: [f64; 3], u: f64| [0, 1, 2].map(|k| val(r + k, x[k] / u));
        let s3 = |r: usize, u: f64| [0, 1, 2].map(|k| sig(r + k) / u);
        a.extended = Some(AccelExtended {
            scale_factor_ppm: v3(KA.start, p.ka.into(), PPM),
            scale_factor_sigma_ppm: s3(KA.start, PPM),
            misalignment_arcsec: LowerMisalignment::from_array(v3(MA.start, p.ma, ARCSEC)),
            misalignment_sigma_arcsec: LowerMisalignment::from_array(s3(MA.start, ARCSEC)),
            lever_arms_m: LeverArms {
                y: v3(ARM.start, p.arm_y_m.into(), 1.0),
                z: v3(ARM.start + 3, p.arm_z_m.into(), 1.0),
            },
            lever_arms_sigma_m: LeverArms { y: s3(ARM.start, 1.0), z: s3(ARM.start + 3, 1.0) },
            time_delay_s: val(TAU.start, p.tau_s),
            time_delay_sigma_s: sig(TAU.start),
        });
    }
    (g, a)
}

fn ident(cfg: &EngineConfig) -> UnitIdent {
    UnitIdent { model: cfg.imu.model.clone(), serial_number: cfg.imu.serial_number.clone() }
}

/// The running estimate (for `Estimate` events): values and sigmas only.
pub fn estimate(cfg: &EngineConfig, nav: &NavCore) -> CalibrationResult {
    let mut r = CalibrationResult::new(ident(cfg));
    let (g, a) = blocks(nav, None);
    r.gyro = Some(g);
    r.accel = Some(a);
    r.run.insert("t_s".into(), json!(nav.last_t_s));
    r.run.insert("steps_found".into(), json!(nav.steps.len()));
    if let Some(v) = nav.last_zupt_residual_m_s {
        r.run.insert(crate::result::RESIDUAL_KEY.into(), json!(v));
    }
    r
}

pub fn final_result(cfg: &EngineConfig, nav: &NavCore, info: &RunInfo) -> CalibrationResult {
    let obs = observability(cfg, nav);
    let observable: Vec<bool> = obs.iter().map(|o| o.observable).collect();
    let mut r = CalibrationResult::new(ident(cfg));
    let (g, a) = blocks(nav, Some(&observable));
    r.gyro = Some(g);
    r.accel = Some(a);
    let mut run = Map::new();
    run.insert("stage".into(), json!(2));
    run.insert("pass".into(), json!(info.pass));
    run.insert("passes".into(), json!(info.passes));
    run.insert("stage1_applied".into(), json!(info.stage1_applied));
    run.insert("filter_model".into(), json!(nav.model().name()));
    run.insert("accelerometers".into(), json!(accelerometer_status(nav, info.stage1_applied)));
    run.insert("samples".into(), json!(info.samples));
    run.insert("lost_samples".into(), json!(nav.lost_samples));
    run.insert("increments".into(), json!(nav.increments));
    run.insert("zero_velocity_updates".into(), json!(nav.zupts));
    run.insert("alignments".into(), json!(nav.alignments));
    let arcsec2 = ARCSEC * ARCSEC;
    let mut steps = Vec::new();
    let mut degraded = Vec::new();
    for s in &nav.steps {
        // Degraded: the step restarted the navigation, or its bridged gaps
        // injected more attitude variance than the level attitude variance
        // its dwells re-learned (what the filter holds at the step's end).
        let relearned = s.var_end[PHI.start] + s.var_end[PHI.start + 1];
        let is_degraded = s.injected.restarts > 0 || s.injected.attitude_var_rad2 > relearned;
        if is_degraded {
            degraded.push(json!(s.index + 1));
        }
        let mut red = Map::new();
        for o in &obs {
            red.insert(o.state.into(), json!(round6(o.reduction_pct[s.index])));
        }
        steps.push(json!({
            "step": s.index + 1,
            "t_start_s": s.t_start_s,
            "t_end_s": s.t_end_s,
            "up_body": s.up_body.map(|u| vec![u[0], u[1], u[2]]),
            "still_s": s.still_s,
            "moving_s": s.moving_s,
            "lost_samples": s.lost_samples,
            "restarts": s.injected.restarts,
            "injected_attitude_var_arcsec2": s.injected.attitude_var_rad2 / arcsec2,
            "injected_velocity_var_m2_s2": s.injected.velocity_var_m2_s2,
            "relearned_level_var_arcsec2": relearned / arcsec2,
            "degraded": is_degraded,
            "variance_reduction_pct": Value::Object(red),
        }));
    }
    let l = &info.link;
    run.insert(
        "link".into(),
        json!({
            "lost_samples": l.lost_samples,
            "bridged_samples": l.bridged_samples,
            "restarts": l.gaps,
            "invalid_samples": l.invalid_samples,
            "implausible_samples": l.implausible_samples,
            "duplicate_samples": l.duplicates,
            "clock_jumps": l.clock_jumps,
            "injected_attitude_var_arcsec2": nav.injected.attitude_var_rad2 / arcsec2,
            "injected_velocity_var_m2_s2": nav.injected.velocity_var_m2_s2,
        }),
    );
    run.insert("steps".into(), Value::Array(steps));
    run.insert("degraded_steps".into(), Value::Array(degraded));
    let mut table = Map::new();
    let mut unobservable = Vec::new();
    for o in &obs {
        if !o.observable {
            unobservable.push(json!(o.state));
        }
        table.insert(
            o.state.into(),
            json!({
                "unit": o.unit,
                "prior_sigma": o.prior_sigma,
                "sigma": o.sigma,
                "sigma_ratio": o.sigma / o.prior_sigma,
                "observable": o.observable,
            }),
        );
    }
    run.insert("observability".into(), Value::Object(table));
    run.insert("unobservable".into(), Value::Array(unobservable));
    run.insert("unobservable_sigma_ratio".into(), json!(cfg.filter.unobservable_sigma_ratio));
    if let Some(v) = stage1_consider(nav) {
        let key = if nav.consider_from_data_sheet { "accel_data_sheet_consider" } else { "stage1_consider" };
        run.insert(key.into(), v);
    }
    r.run = run;
    r
}

/// How the accelerometers' scale factor and misalignment were handled (the
/// certificate's line).
fn accelerometer_status(nav: &NavCore, stage1_applied: bool) -> &'static str {
    match (nav.model(), stage1_applied) {
        (FilterModel::Extended, true) => "calibrated: stage 1, refined in stage 2 (extended model)",
        (FilterModel::Extended, false) => "calibrated in stage 2 (extended model)",
        (FilterModel::Paper21, true) => "calibrated: stage 1",
        (FilterModel::Paper21, false) if nav.consider_from_data_sheet => {
            "UNCALIBRATED: scale factor and misalignment not estimated; the data sheet's uncertainty is in the gyro sigmas"
        }
        (FilterModel::Paper21, false) => {
            "UNCALIBRATED: scale factor and misalignment not estimated, and no data-sheet uncertainty given (imu.accel_*_sigma_*)"
        }
    }
}

/// The 1-sigma fields of the result (gyro and accel blocks) from variances.
fn sigma_fields(var: &StateVec) -> Value {
    let sig = |i: usize| var[i].max(0.0).sqrt() / unit_of(i).0;
    let v3 = |r: super::filter::model::StateRange| json!([sig(r.start), sig(r.start + 1), sig(r.start + 2)]);
    let mut m = [0.0; 6];
    for (k, v) in m.iter_mut().enumerate() {
        *v = sig(MIS.start + k);
    }
    json!({
        "gyro": {
            "bias_sigma_deg_h": v3(EPS),
            "scale_factor_sigma_ppm": v3(DK),
            "misalignment_sigma_arcsec": Misalignment::from_array(m),
        },
        "accel": { "bias_sigma_m_s2": v3(NABLA) },
    })
}

/// `run.stage1_consider`: the applied stage-1 record's uncertainty in this
/// result's sigmas (none without a record).
fn stage1_consider(nav: &NavCore) -> Option<Value> {
    let con = nav.consider()?;
    let c_unit = |j: usize| if j < 3 { (PPM, "ppm") } else { (ARCSEC, "arcsec") };
    let mut params = Map::new();
    for (j, name) in CONSIDER_NAMES.iter().enumerate() {
        let (u, unit) = c_unit(j);
        params.insert((*name).into(), json!({ "sigma": con.var_c[j].sqrt() / u, "unit": unit }));
    }
    let mut sens = Map::new();
    for (i, state) in STATE_NAMES.iter().enumerate().take(nav.active_states().end).skip(NN) {
        let row: Map<String, Value> = CONSIDER_NAMES
            .iter()
            .enumerate()
            .map(|(j, c)| (c.to_string(), json!(con.s[(i, j)] * c_unit(j).0 / unit_of(i).0)))
            .collect();
        sens.insert((*state).into(), Value::Object(row));
    }
    let note = if nav.consider_from_data_sheet {
        "the *_sigma fields include the data sheet's accelerometer scale-factor and misalignment uncertainty (imu.accel_scale_factor_sigma_ppm, imu.accel_misalignment_sigma_arcsec), which paper21 does not estimate (consider analysis): sigma^2 = filter^2 + data_sheet^2; the 'stage1' part below is the data sheet's"
    } else {
        "the *_sigma fields include the applied stage-1 record's uncertainty in the accelerometer scale factor and misalignment, which stage 2 does not estimate (consider analysis): sigma^2 = filter^2 + stage1^2, both parts given here"
    };
    Some(json!({
        "note": note,
        "parameters": Value::Object(params),
        "filter": sigma_fields(&nav.filter_var()),
        "stage1": sigma_fields(&con.diag()),
        "sensitivity_note": "d(estimate)/d(applied stage-1 value): how far each stage-2 estimate (result units) moves per ppm or arcsec of the applied record; the record's own error c = truth - record puts -sensitivity * c into the estimate",
        "sensitivity": Value::Object(sens),
    }))
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// The observability table of a result, as text: per parameter state its
/// prior and final sigma, the verdict, and the variance reduction (percent)
/// each step of the path achieved.
pub fn observability_of(r: &CalibrationResult) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let (Some(Value::Object(obs)), steps) = (r.run.get("observability"), r.run.get("steps").and_then(|v| v.as_array()))
    else {
        return s;
    };
    let steps = steps.cloned().unwrap_or_default();
    let _ = write!(
        s,
        "\nobservability (variance reduction per step, %)\n{:<8} {:>7} {:>12} {:>11} {:<13}",
        "state", "unit", "prior sigma", "sigma", "verdict"
    );
    for st in &steps {
        let _ = write!(s, " {:>5}", format!("s{}", st["step"].as_u64().unwrap_or(0)));
    }
    s.push('\n');
    for name in &STATE_NAMES[NN..] {
        let Some(o) = obs.get(*name) else { continue };
        let f = |k: &str| o[k].as_f64().unwrap_or(f64::NAN);
        let verdict = if o["observable"].as_bool().unwrap_or(false) { "observable" } else { "UNOBSERVABLE" };
        // Two significant digits whatever the unit (an accel bias is ~4e-6 m/s^2).
        let sig2 = |x: f64| format!("{x:.d$}", d = super::units::decimals_for(x));
        let _ = write!(
            s,
            "{:<8} {:>7} {:>12} {:>11} {:<13}",
            name,
            o["unit"].as_str().unwrap_or(""),
            sig2(f("prior_sigma")),
            sig2(f("sigma")),
            verdict
        );
        for st in &steps {
            let v = st["variance_reduction_pct"][*name].as_f64().unwrap_or(f64::NAN);
            let _ = write!(s, " {:>5.0}", v);
        }
        s.push('\n');
    }
    let degraded = r.run.get("degraded_steps").and_then(|v| v.as_array()).map(|v| v.len()).unwrap_or(0);
    let _ = writeln!(
        s,
        "steps found {}, degraded {}, lost samples {}, passes {}",
        steps.len(),
        degraded,
        r.run.get("lost_samples").and_then(|v| v.as_u64()).unwrap_or(0),
        r.run.get("passes").and_then(|v| v.as_u64()).unwrap_or(0)
    );
    s
}
