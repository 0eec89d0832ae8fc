//! The calibration certificate of a run, as self-contained HTML (inline SVG,
//! inline CSS, no scripts, no external resources) and as Markdown with the
//! same content (the plots beside it as SVG files).

use std::fmt::Write as _;

use serde_json::Value;

pub use crate::engine::units::decimals_for;
use crate::result::CalibrationResult;
use crate::verify::station::StoredVerification;

use super::config::{SpecConfig, Verdict};
use super::convergence::Convergence;
use super::params::{parameters, Group, Kind, Param};
use super::plots::{convergence_figure, residual_figure, Panel};

/// Identification of the run that is not in the result file itself (from the
/// store): shown first, in this order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunMeta {
    pub entries: Vec<(String, String)>,
}

impl RunMeta {
    pub fn push(&mut self, k: impl Into<String>, v: impl Into<String>) {
        self.entries.push((k.into(), v.into()));
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("the result file's run.convergence is malformed ({0}); re-run `station replay` to rebuild it")]
    Convergence(serde_json::Error),
    #[error("drawing a plot: {0}")]
    Plot(#[source] crate::svg::DrawError),
}

/// A figure: caption, file name for the Markdown version, SVG text.
#[derive(Debug, Clone)]
pub struct Figure {
    pub file: String,
    pub caption: String,
    pub svg: String,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub html: String,
    pub markdown: String,
    pub figures: Vec<Figure>,
    /// Every parameter passed its limits and was observable.
    pub passed: bool,
}

/// One row of the parameter table.
#[derive(Debug, Clone)]
pub struct ParamRow {
    pub param: Param,
    pub verdict: Verdict,
}

/// The parameters with their verdicts; a parameter is unobservable when the
/// result lists its state in `run.unobservable` or has no number.
pub fn assess(result: &CalibrationResult, spec: &SpecConfig) -> Vec<ParamRow> {
    let unobservable: Vec<&str> = result
        .run
        .get("unobservable")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    parameters(result)
        .into_iter()
        .map(|p| {
            let observable = !(p.group != Group::AccelStage1 && unobservable.contains(&p.symbol().as_str()));
            let verdict = spec.verdict(&p, observable);
            ParamRow { param: p, verdict }
        })
        .collect()
}

/// The parameters of `result` out of `spec`, each as "symbol verdict".
pub fn spec_failures(result: &CalibrationResult, spec: &SpecConfig) -> Vec<String> {
    assess(result, spec)
        .iter()
        .filter(|r| !r.verdict.passed())
        .map(|r| format!("{} {}", r.param.symbol(), r.verdict.label()))
        .collect()
}

/// Why a compensation file should not be written from `result`: the
/// parameters that fail the spec, and the degraded steps. Empty: none.
pub fn compensation_objections(result: &CalibrationResult, spec: &SpecConfig) -> Vec<String> {
    let mut why = Vec::new();
    let failed = spec_failures(result, spec);
    if assess(result, spec).is_empty() {
        why.push("the result holds no parameters".to_string());
    } else if !failed.is_empty() {
        why.push(format!("it fails its spec ({})", failed.join(", ")));
    }
    if let Some(d) = result.run.get("degraded_steps").and_then(Value::as_array).filter(|d| !d.is_empty()) {
        let steps: Vec<String> = d.iter().map(|v| v.to_string()).collect();
        why.push(format!("steps {} are degraded by lost data", steps.join(", ")));
    }
    why
}

fn fmt_num(x: f64, decimals: usize) -> String {
    if x.is_finite() {
        format!("{x:.decimals$}")
    } else {
        "—".into()
    }
}

fn fmt_limit(x: f64) -> String {
    format!("{x}")
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn md_esc(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

fn json_scalar(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        Value::Bool(b) => Some(b.to_string()),
        Value::Array(a) if a.iter().all(|x| !x.is_object() && !x.is_array()) => {
            Some(a.iter().filter_map(json_scalar).collect::<Vec<_>>().join(", "))
        }
        _ => None,
    }
}

/// A table as header + rows of plain strings; rendered to both formats.
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
    /// Per row: a CSS class for HTML (pass/fail colouring), or empty.
    classes: Vec<&'static str>,
}

impl Table {
    fn new(header: &[&str]) -> Self {
        Self { header: header.iter().map(|s| s.to_string()).collect(), rows: Vec::new(), classes: Vec::new() }
    }

    fn row(&mut self, cells: Vec<String>, class: &'static str) {
        self.rows.push(cells);
        self.classes.push(class);
    }

    fn html(&self, out: &mut String) {
        out.push_str("<table>\n<thead><tr>");
        for h in &self.header {
            let _ = write!(out, "<th>{}</th>", esc(h));
        }
        out.push_str("</tr></thead>\n<tbody>\n");
        for (r, c) in self.rows.iter().zip(&self.classes) {
            if c.is_empty() {
                out.push_str("<tr>");
            } else {
                let _ = write!(out, "<tr class=\"{c}\">");
            }
            for cell in r {
                let _ = write!(out, "<td>{}</td>", esc(cell));
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody>\n</table>\n");
    }

    fn markdown(&self, out: &mut String) {
        let _ = writeln!(out, "| {} |", self.header.iter().map(|h| md_esc(h)).collect::<Vec<_>>().join(" | "));
        let _ = writeln!(out, "|{}", "---|".repeat(self.header.len()));
        for r in &self.rows {
            let _ = writeln!(out, "| {} |", r.iter().map(|c| md_esc(c)).collect::<Vec<_>>().join(" | "));
        }
        out.push('\n');
    }
}

/// Keys of the result's `run` map shown in the identification table, with labels.
const RUN_FIELDS: [(&str, &str); 21] = [
    ("station", "Station"),
    ("operator", "Operator"),
    ("started", "Started"),
    ("ended", "Ended"),
    ("run_id", "Run id"),
    ("table", "Rate table"),
    ("table_ident", "Rate table"),
    ("capture", "Capture"),
    ("imu_ident", "IMU identification"),
    ("config_digest", "Config digest (SHA-256)"),
    ("stage", "Stage"),
    ("mode", "Mode"),
    ("passes", "Passes"),
    ("stage1_applied", "Stage-1 compensation applied"),
    ("filter_model", "Stage-2 error model"),
    ("accelerometers", "Accelerometers"),
    ("samples", "Samples"),
    ("lost_samples", "Lost samples"),
    ("zero_velocity_updates", "Zero-velocity updates"),
    ("alignments", "Alignments"),
    ("degraded_steps", "Degraded steps"),
];

fn ident_table(result: &CalibrationResult, meta: &RunMeta) -> Table {
    let mut t = Table::new(&["Item", "Value"]);
    t.row(vec!["IMU model".into(), result.imu.model.clone()], "");
    t.row(vec!["IMU serial number".into(), result.imu.serial_number.clone()], "");
    let mut shown: Vec<String> = Vec::new();
    for (k, v) in &meta.entries {
        t.row(vec![k.clone(), v.clone()], "");
        shown.push(k.to_lowercase());
    }
    for (key, label) in RUN_FIELDS {
        if shown.contains(&label.to_lowercase()) {
            continue;
        }
        let value = match (key, result.run.get(key)) {
            // The stage-1 record stage 2 applied (an object), or false.
            ("stage1_applied", Some(Value::Object(o))) => Some(format!(
                "record {} of {} ({})",
                o.get("id").and_then(json_scalar).unwrap_or_default(),
                o.get("date").and_then(json_scalar).unwrap_or_default(),
                o.get("path").and_then(json_scalar).unwrap_or_default()
            )),
            ("stage1_applied", Some(Value::Bool(false))) => Some("none".into()),
            (_, v) => v.and_then(json_scalar),
        };
        match value {
            Some(v) => {
                t.row(vec![label.into(), if v.is_empty() { "none".into() } else { v }], "");
                shown.push(label.to_lowercase());
            }
            None if ["station", "operator", "started", "table", "imu_ident", "config_digest"].contains(&key)
                && !(key == "table" && result.run.contains_key("table_ident")) =>
            {
                t.row(vec![label.into(), "not recorded".into()], "")
            }
            None => {}
        }
    }
    if let Some(l) = result.run.get("link").and_then(Value::as_object) {
        let n = |k: &str| l.get(k).and_then(Value::as_u64).unwrap_or(0);
        let sig = |k: &str| l.get(k).and_then(Value::as_f64).unwrap_or(0.0).max(0.0).sqrt();
        t.row(
            vec![
                "Link".into(),
                format!(
                    "{} samples lost, {} bridged, {} restarts; {} invalid, {} implausible, {} duplicate dropped; \
                     injected attitude sigma {:.2} arcsec, velocity sigma {:.2} mm/s",
                    n("lost_samples"),
                    n("bridged_samples"),
                    n("restarts"),
                    n("invalid_samples"),
                    n("implausible_samples"),
                    n("duplicate_samples"),
                    sig("injected_attitude_var_arcsec2"),
                    1e3 * sig("injected_velocity_var_m2_s2"),
                ),
            ],
            "",
        );
    }
    t
}

fn param_table(rows: &[ParamRow], spec: &SpecConfig) -> Table {
    let mut t = Table::new(&[
        "Block",
        "Parameter",
        "Symbol",
        "Value",
        "1-sigma",
        "Unit",
        "Limit |value|",
        "Limit 1-sigma",
        "Verdict",
    ]);
    for r in rows {
        let p = &r.param;
        let d = decimals_for(p.sigma);
        let l = spec.limit(p.group, p.kind);
        t.row(
            vec![
                p.group.title().into(),
                format!("{} {}", p.kind.title(), p.key),
                p.symbol(),
                fmt_num(p.value, d),
                fmt_num(p.sigma, d),
                p.unit.into(),
                fmt_limit(l.max_abs),
                fmt_limit(l.max_sigma),
                r.verdict.label().into(),
            ],
            if r.verdict.passed() { "pass" } else { "fail" },
        );
    }
    t
}

/// The engine's observability table (`run.observability`, `run.steps`): per
/// state the prior and final 1-sigma and the variance reduction of each step.
fn observability_table(result: &CalibrationResult) -> Option<Table> {
    let obs = result.run.get("observability")?.as_object()?;
    let steps: Vec<&serde_json::Map<String, Value>> = result
        .run
        .get("steps")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_object).collect())
        .unwrap_or_default();
    let mut header: Vec<String> =
        ["State", "Unit", "Prior 1-sigma", "Final 1-sigma", "Observable"].iter().map(|s| s.to_string()).collect();
    for (i, s) in steps.iter().enumerate() {
        let n = s.get("step").and_then(Value::as_u64).unwrap_or(i as u64 + 1);
        header.push(format!("Step {n} %"));
    }
    let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut t = Table::new(&header_refs);
    // The parameters' order (the filter's state order), then anything else.
    let mut order: Vec<String> = Vec::new();
    for g in [Group::Accel, Group::Gyro] {
        for k in [Kind::Bias, Kind::ScaleFactor, Kind::Misalignment] {
            let keys: &[&str] =
                if k == Kind::Misalignment { &crate::result::Misalignment::KEYS } else { &super::params::AXES };
            if g == Group::Accel && k != Kind::Bias {
                continue;
            }
            for key in keys {
                let p = Param { group: g, kind: k, key, value: 0.0, sigma: 0.0, unit: "" };
                order.push(p.symbol());
            }
        }
    }
    for k in obs.keys() {
        if !order.contains(k) {
            order.push(k.clone());
        }
    }
    for state in order {
        let Some(o) = obs.get(&state) else { continue };
        let num = |k: &str| o.get(k).and_then(Value::as_f64);
        let sigma = num("sigma").unwrap_or(f64::NAN);
        let d = decimals_for(sigma);
        let observable = o.get("observable").and_then(Value::as_bool);
        let mut row = vec![
            state.clone(),
            o.get("unit").and_then(Value::as_str).unwrap_or("").to_string(),
            fmt_num(num("prior_sigma").unwrap_or(f64::NAN), d),
            fmt_num(sigma, d),
            match observable {
                Some(true) => "yes".into(),
                Some(false) => "NO".into(),
                None => "?".into(),
            },
        ];
        for s in &steps {
            let v = s.get("variance_reduction_pct").and_then(|m| m.get(&state)).and_then(Value::as_f64);
            row.push(v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "—".into()));
        }
        t.row(row, if observable == Some(false) { "fail" } else { "" });
    }
    Some(t)
}

fn steps_table(result: &CalibrationResult) -> Option<Table> {
    let steps = result.run.get("steps")?.as_array()?;
    let mut t = Table::new(&[
        "Step",
        "Start, s",
        "End, s",
        "Up (body)",
        "Still, s",
        "Moving, s",
        "Lost samples",
        "Restarts",
        "Injected attitude sigma, arcsec",
        "Degraded",
    ]);
    for (i, s) in steps.iter().enumerate() {
        let f = |k: &str| s.get(k).and_then(Value::as_f64).map(|x| format!("{x:.1}")).unwrap_or_else(|| "—".into());
        let up = s
            .get("up_body")
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .map(|x| x.as_f64().map(|x| format!("{x:+.2}")).unwrap_or_default())
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_else(|| "—".into());
        let degraded = s.get("degraded").and_then(Value::as_bool).unwrap_or(false);
        t.row(
            vec![
                s.get("step").and_then(Value::as_u64).unwrap_or(i as u64 + 1).to_string(),
                f("t_start_s"),
                f("t_end_s"),
                up,
                f("still_s"),
                f("moving_s"),
                s.get("lost_samples").and_then(Value::as_u64).map(|x| x.to_string()).unwrap_or_else(|| "—".into()),
                s.get("restarts").and_then(Value::as_u64).map(|x| x.to_string()).unwrap_or_else(|| "—".into()),
                s.get("injected_attitude_var_arcsec2")
                    .and_then(Value::as_f64)
                    .map(|x| format!("{:.2}", x.max(0.0).sqrt()))
                    .unwrap_or_else(|| "—".into()),
                if degraded { "DEGRADED".into() } else { "no".into() },
            ],
            if degraded { "fail" } else { "" },
        );
    }
    Some(t)
}

fn figures(result: &CalibrationResult, conv: &Convergence) -> Result<Vec<Figure>, ReportError> {
    let mut out = Vec::new();
    let params = parameters(result);
    let groups: [(Group, Kind, &str, &str, usize); 11] = [
        (Group::Gyro, Kind::Bias, "gyro_bias", "Gyro bias estimates with 1-sigma band (paper fig. 2)", 3),
        (
            Group::Gyro,
            Kind::ScaleFactor,
            "gyro_scale_factor",
            "Gyro scale factor error estimates with 1-sigma band (paper fig. 3)",
            3,
        ),
        (
            Group::Gyro,
            Kind::Misalignment,
            "gyro_misalignment",
            "Gyro misalignment estimates with 1-sigma band (paper fig. 4)",
            3,
        ),
        (Group::Accel, Kind::Bias, "accel_bias", "Accelerometer bias estimates with 1-sigma band", 3),
        (Group::Accel, Kind::ScaleFactor, "accel_scale_factor", "Accelerometer scale factor (extended model)", 3),
        (Group::Accel, Kind::Misalignment, "accel_misalignment", "Accelerometer misalignment (extended model)", 3),
        (Group::Accel, Kind::LeverArm, "accel_lever_arm", "Accelerometer positions, size effect (extended model)", 3),
        (Group::Accel, Kind::TimeDelay, "accel_time_delay", "Accelerometer delay (extended model)", 1),
        (Group::AccelStage1, Kind::Bias, "accel_stage1_bias", "Stage-1 accelerometer bias", 3),
        (Group::AccelStage1, Kind::ScaleFactor, "accel_stage1_scale_factor", "Stage-1 accelerometer scale factor", 3),
        (Group::AccelStage1, Kind::Misalignment, "accel_stage1_misalignment", "Stage-1 accelerometer misalignment", 3),
    ];
    for (g, k, file, caption, cols) in groups {
        let panels: Vec<Panel> = params
            .iter()
            .filter(|p| p.group == g && p.kind == k)
            .filter_map(|p| {
                let history = conv.param(&p.id())?;
                let d = decimals_for(p.sigma);
                Some(Panel {
                    title: format!("{}: {} ± {} {}", p.symbol(), fmt_num(p.value, d), fmt_num(p.sigma, d), p.unit),
                    history,
                })
            })
            .collect();
        if panels.is_empty() {
            continue;
        }
        let svg = convergence_figure(conv, &panels, cols).map_err(ReportError::Plot)?;
        out.push(Figure { file: format!("{file}.svg"), caption: caption.into(), svg });
    }
    if let Some(svg) = residual_figure(conv).map_err(ReportError::Plot)? {
        out.push(Figure {
            file: "velocity_residuals.svg".into(),
            caption: "Velocity residuals (east, north, up) at the zero-velocity updates".into(),
            svg,
        });
    }
    Ok(out)
}

const CSS: &str = "body{font-family:sans-serif;margin:2em;color:#222;max-width:1100px}\
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}\
td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}\
td:first-child,th:first-child{text-align:left}\
tr.pass td:last-child{color:#1b5e20;font-weight:bold}tr.fail td{background:#ffebee}\
.verdict{font-size:1.3em;font-weight:bold;padding:4px 10px;display:inline-block}\
.verdict.pass{background:#e8f5e9;color:#1b5e20}.verdict.fail{background:#ffebee;color:#b71c1c}\
figure{margin:1em 0}figcaption{font-size:0.9em;color:#555}svg{max-width:100%;height:auto}";

/// The Verification section (`station run --stage verify`): its text
/// (HTML, Markdown) and its two figures, numbered from `first_figure`.
struct VerificationSection {
    html: String,
    markdown: String,
    figures: Vec<Figure>,
}

fn verification_section(sv: &StoredVerification, first_figure: usize) -> Result<VerificationSection, ReportError> {
    let v = &sv.verification;
    let (w, wo) = (&v.with_comp, &v.without_comp);
    let c = &v.verified;
    let stage1 = match c.stage1.as_ref().and_then(|s| s.get("id")).and_then(Value::as_str) {
        Some(id) => format!(", with the stage-1 record {id} under it"),
        None => String::new(),
    };
    let intro = format!(
        "Navigation acceptance test (verification run {}, ended {}): the stage-2 compensation of run {} \
         (calibrated {} to {} on station {}){stage1} applied to a static capture of {:.1} min recorded on the \
         mount; alignment over the first {:.0} s of stillness, then {:.1} min of unaided free-inertial \
         navigation. The same capture navigated without the compensation beside it.",
        sv.run,
        sv.ended.as_deref().unwrap_or("-"),
        c.run,
        c.started,
        c.ended.as_deref().unwrap_or("-"),
        c.station,
        v.recorded_s / 60.0,
        w.align_s,
        w.metrics.duration_s / 60.0
    );
    let p = w.prediction.as_ref();
    let predicted = |f: &dyn Fn(&crate::verify::Prediction) -> (f64, [f64; 2]), d: usize| match p {
        Some(p) => {
            let (m, [lo, hi]) = f(p);
            format!("{} ({} to {})", fmt_num(m, d), fmt_num(lo, d), fmt_num(hi, d))
        }
        None => "—".into(),
    };
    let mut t = Table::new(&["Quantity", "With compensation", "Without compensation", "Predicted: median (95 %)"]);
    t.row(
        vec![
            "Drift rate (nmi/h)".into(),
            fmt_num(w.metrics.drift_nmi_h, 3),
            fmt_num(wo.metrics.drift_nmi_h, 3),
            predicted(&|p| (p.drift_nmi_h_median, p.drift_nmi_h_interval), 3),
        ],
        if v.passed() { "pass" } else { "fail" },
    );
    t.row(
        vec![
            "CEP (m)".into(),
            fmt_num(w.metrics.cep_m, 1),
            fmt_num(wo.metrics.cep_m, 1),
            predicted(&|p| (p.cep_m_median, p.cep_m_interval), 1),
        ],
        "",
    );
    for (label, a, b, d) in [
        ("Final radial error (m)", w.metrics.final_radial_error_m, wo.metrics.final_radial_error_m, 1),
        ("Largest radial error (m)", w.metrics.max_radial_error_m, wo.metrics.max_radial_error_m, 1),
        ("Velocity error, rms (m/s)", w.metrics.velocity_error_rms_m_s, wo.metrics.velocity_error_rms_m_s, 3),
        ("Velocity error, largest (m/s)", w.metrics.velocity_error_max_m_s, wo.metrics.velocity_error_max_m_s, 3),
        ("Navigation (min)", w.metrics.duration_s / 60.0, wo.metrics.duration_s / 60.0, 1),
    ] {
        t.row(vec![label.into(), fmt_num(a, d), fmt_num(b, d), "—".into()], "");
    }
    let rule = v.rule_text();
    let improvement = format!("The compensation lowers the drift {:.1} times.", v.improvement());
    let basis = p.map(|p| {
        format!(
            "Prediction: {} runs; gyro bias sigma {:.4} {:.4} {:.4} deg/h, accelerometer bias sigma {:.1} {:.1} {:.1} ug, \
             ARW {} deg/sqrt(h), VRW {} ug/sqrt(Hz). {}.",
            p.runs,
            p.gyro_bias_sigma_deg_h[0],
            p.gyro_bias_sigma_deg_h[1],
            p.gyro_bias_sigma_deg_h[2],
            p.accel_bias_sigma_ug[0],
            p.accel_bias_sigma_ug[1],
            p.accel_bias_sigma_ug[2],
            p.arw_deg_rth,
            p.vrw_ug_rthz,
            p.rule
        )
    });
    let n = &v.noise;
    let mut nt = Table::new(&["Noise of the capture", "x", "y", "z", "Data sheet"]);
    let cells = |x: &Option<[f64; 3]>, d: usize| match x {
        Some(a) => a.iter().map(|v| fmt_num(*v, d)).collect::<Vec<_>>(),
        None => vec!["—".into(); 3],
    };
    let mut row = vec!["ARW (deg/sqrt(h))".to_string()];
    row.extend(cells(&n.measured_arw_deg_rth, 4));
    row.push(fmt_num(n.datasheet_arw_deg_rth, 4));
    nt.row(row, "");
    let mut row = vec!["VRW (ug/sqrt(Hz))".to_string()];
    row.extend(cells(&n.measured_vrw_ug_rthz, 2));
    row.push(fmt_num(n.datasheet_vrw_ug_rthz, 2));
    nt.row(row, "");
    let noise_note = match &n.unavailable {
        Some(why) => format!("No noise measurement from the capture: {why}."),
        None => format!("Allan variance of {} still stretch(es), {:.0} s (`station noise`).", n.stretches, n.still_s),
    };
    let notes: Vec<String> = w.notes.iter().chain(&wo.notes).cloned().collect();
    let mut figures = Vec::new();
    for (file, caption, ver) in [
        ("verify_position_error", "Position error of the static unit with the compensation: east, north, radial; dashed: the fitted drift rate and the predicted 97.5 % bound", w),
        ("verify_position_error_no_comp", "Position error of the same capture without the compensation", wo),
    ] {
        let svg = crate::verify::plot::position_error_figure(ver).map_err(ReportError::Plot)?;
        figures.push(Figure { file: format!("{file}.svg"), caption: caption.into(), svg });
    }

    let mut h = String::new();
    h.push_str("<h2 id=\"verification\">Verification</h2>\n");
    let _ = writeln!(h, "<p>{}</p>", esc(&intro));
    t.html(&mut h);
    let _ = writeln!(
        h,
        "<p id=\"verification-verdict\" class=\"{}\">{}</p>",
        if v.passed() { "pass" } else { "fail" },
        esc(&format!("{rule} {improvement}"))
    );
    if let Some(b) = &basis {
        let _ = writeln!(h, "<p>{}</p>", esc(b));
    }
    nt.html(&mut h);
    let _ = writeln!(h, "<p>{}</p>", esc(&noise_note));
    for note in &notes {
        let _ = writeln!(h, "<p>Note: {}</p>", esc(note));
    }
    for (i, f) in figures.iter().enumerate() {
        let _ = write!(
            h,
            "<figure id=\"fig-{}\">\n{}\n<figcaption>Figure {}: {}</figcaption>\n</figure>\n",
            f.file.trim_end_matches(".svg"),
            inline_svg(&f.svg),
            first_figure + i,
            esc(&f.caption)
        );
    }

    let mut m = String::new();
    m.push_str("## Verification\n\n");
    let _ = writeln!(m, "{}\n", md_esc(&intro));
    t.markdown(&mut m);
    let _ = writeln!(m, "**{}** {}\n", md_esc(&rule), md_esc(&improvement));
    if let Some(b) = &basis {
        let _ = writeln!(m, "{}\n", md_esc(b));
    }
    nt.markdown(&mut m);
    let _ = writeln!(m, "{}\n", md_esc(&noise_note));
    for note in &notes {
        let _ = writeln!(m, "Note: {}\n", md_esc(note));
    }
    for (i, f) in figures.iter().enumerate() {
        let _ = writeln!(m, "![Figure {}: {}]({})\n", first_figure + i, f.caption, f.file);
        let _ = writeln!(m, "*Figure {}: {}*\n", first_figure + i, f.caption);
    }
    Ok(VerificationSection { html: h, markdown: m, figures })
}

/// An SVG document as an inline element (its XML declaration dropped).
fn inline_svg(svg: &str) -> &str {
    let svg = svg.trim_start_matches(|c| c != '<');
    let svg = svg.strip_prefix("<?xml").map(|s| &s[s.find("?>").map_or(0, |i| i + 2)..]).unwrap_or(svg);
    svg.trim()
}

/// Build the report. Deterministic: the same inputs give the same bytes.
pub fn render(result: &CalibrationResult, spec: &SpecConfig, meta: &RunMeta) -> Result<Report, ReportError> {
    render_with(result, spec, meta, None)
}

/// [`render`], with the Verification section when the calibration has a
/// stored verification (`station run --stage verify`).
pub fn render_with(
    result: &CalibrationResult,
    spec: &SpecConfig,
    meta: &RunMeta,
    verification: Option<&StoredVerification>,
) -> Result<Report, ReportError> {
    let rows = assess(result, spec);
    let passed = !rows.is_empty() && rows.iter().all(|r| r.verdict.passed());
    let conv = Convergence::from_result(result).map_err(ReportError::Convergence)?;
    let mut figs = match &conv {
        Some(c) => figures(result, c)?,
        None => Vec::new(),
    };
    let vsec = verification.map(|v| verification_section(v, figs.len() + 1)).transpose()?;
    let title = format!("Calibration certificate: {} {}", result.imu.model, result.imu.serial_number);
    let verdict = if passed { "PASS" } else { "FAIL" };
    let failed: Vec<String> = rows.iter().filter(|r| !r.verdict.passed()).map(|r| r.param.symbol()).collect();
    let verdict_note = if rows.is_empty() {
        "the result holds no parameters".to_string()
    } else if passed {
        format!("all {} parameters within the spec limits", rows.len())
    } else {
        format!("{} of {} parameters out of spec: {}", failed.len(), rows.len(), failed.join(", "))
    };
    let ident = ident_table(result, meta);
    let ptab = param_table(&rows, spec);
    let otab = observability_table(result);
    let stab = steps_table(result);
    let notes = [
        "Values and 1-sigma from the Kalman filter's covariance, in the paper's units: gyro bias deg/h, scale factor ppm, misalignment arcsec; accelerometer bias m/s^2.",
        "Error model (docs/icd.md section 5): w_meas = w + eps + dK w + M w, M_xy = row x (sensing axis), column y; f_meas = f + nabla.",
        "Verdict: FAIL (value) when |value| exceeds the spec's max_abs, FAIL (sigma) when the 1-sigma exceeds max_sigma, FAIL (unobservable) when the path left the parameter unobservable. Limits from the [spec] section of the station config.",
        "Observability: per state, the percentage of its variance at the start of each step that the step removed.",
        "Plots: estimate (line) and 1-sigma band against IMU time from the first event; grey vertical lines mark the path steps; bands wider than the axis are clipped.",
    ];

    // HTML
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n",
        esc(&title)
    );
    let _ = writeln!(h, "<h1>{}</h1>", esc(&title));
    let _ = writeln!(
        h,
        "<p><span class=\"verdict {}\" id=\"verdict\">{verdict}</span> {}</p>",
        verdict.to_lowercase(),
        esc(&verdict_note)
    );
    h.push_str("<h2>Identification</h2>\n");
    ident.html(&mut h);
    h.push_str("<h2>Calibrated parameters</h2>\n");
    ptab.html(&mut h);
    if let Some(t) = &otab {
        h.push_str("<h2>Observability per step</h2>\n");
        t.html(&mut h);
    }
    if let Some(t) = &stab {
        h.push_str("<h2>Path steps</h2>\n");
        t.html(&mut h);
    }
    // What the sigmas rest on (filter.noise, src/noise/dwell.rs).
    let noise = crate::noise::dwell::RunNoise::of_result(result).map(|n| n.statement());
    if let Some((on, warning)) = &noise {
        h.push_str("<h2>Noise</h2>\n");
        if let Some(w) = warning {
            let _ = writeln!(
                h,
                "<p class=\"fail\" id=\"noise-warning\" style=\"background:#ffebee;color:#b71c1c;padding:4px\">{}</p>",
                esc(w)
            );
        }
        let _ = writeln!(h, "<p id=\"noise-source\">{}</p>", esc(on));
    }
    h.push_str("<h2>Convergence</h2>\n");
    if figs.is_empty() {
        h.push_str("<p>The result file carries no convergence history (run.convergence).</p>\n");
    }
    for (i, f) in figs.iter().enumerate() {
        let _ = write!(
            h,
            "<figure id=\"fig-{}\">\n{}\n<figcaption>Figure {}: {}</figcaption>\n</figure>\n",
            f.file.trim_end_matches(".svg"),
            inline_svg(&f.svg),
            i + 1,
            esc(&f.caption)
        );
    }
    if let Some(v) = &vsec {
        h.push_str(&v.html);
    }
    h.push_str("<h2>Notes</h2>\n<ul>\n");
    for n in notes {
        let _ = writeln!(h, "<li>{}</li>", esc(n));
    }
    h.push_str("</ul>\n</body>\n</html>\n");

    // Markdown
    let mut m = String::new();
    let _ = writeln!(m, "# {title}\n");
    let _ = writeln!(m, "**{verdict}**: {verdict_note}\n");
    m.push_str("## Identification\n\n");
    ident.markdown(&mut m);
    m.push_str("## Calibrated parameters\n\n");
    ptab.markdown(&mut m);
    if let Some(t) = &otab {
        m.push_str("## Observability per step\n\n");
        t.markdown(&mut m);
    }
    if let Some(t) = &stab {
        m.push_str("## Path steps\n\n");
        t.markdown(&mut m);
    }
    if let Some((on, warning)) = &noise {
        m.push_str("## Noise\n\n");
        if let Some(w) = warning {
            let _ = writeln!(m, "**{}**\n", md_esc(w));
        }
        let _ = writeln!(m, "{}\n", md_esc(on));
    }
    m.push_str("## Convergence\n\n");
    if figs.is_empty() {
        m.push_str("The result file carries no convergence history (run.convergence).\n\n");
    }
    for (i, f) in figs.iter().enumerate() {
        let _ = writeln!(m, "![Figure {}: {}]({})\n", i + 1, f.caption, f.file);
        let _ = writeln!(m, "*Figure {}: {}*\n", i + 1, f.caption);
    }
    if let Some(v) = vsec {
        m.push_str(&v.markdown);
        figs.extend(v.figures);
    }
    m.push_str("## Notes\n\n");
    for n in notes {
        let _ = writeln!(m, "- {n}");
    }
    Ok(Report { html: h, markdown: m, figures: figs, passed })
}
