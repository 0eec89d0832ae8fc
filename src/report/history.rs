//! The calibration history of one unit: every calibration's parameters, and
//! a flag when a parameter moved between consecutive calibrations by more
//! than their combined uncertainty allows.
//!
//! The rule: between calibrations a (earlier) and b (later) of the same
//! parameter, flag `|b - a| > 3 * sqrt(sigma_a^2 + sigma_b^2)`. For an
//! unchanged unit the difference has that combined 1-sigma, so a flag is a
//! 3-sigma event by chance (about 0.3% per parameter per pair).

use std::fmt::Write as _;

use serde::Serialize;

use crate::result::CalibrationResult;

use super::params::{parameters, Param};
use super::plots::{trend_figure, TrendPanel};

/// The threshold, in combined sigmas, of a flagged move.
pub const MOVE_SIGMAS: f64 = 3.0;

/// One calibration of the unit (from the store).
#[derive(Debug, Clone)]
pub struct HistoryEntry {
    pub run_id: String,
    /// As the store records it (RFC 3339).
    pub started: String,
    pub result: CalibrationResult,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Move {
    pub parameter: String,
    pub unit: String,
    pub from_run: String,
    pub to_run: String,
    pub from_value: f64,
    pub to_value: f64,
    pub delta: f64,
    pub combined_sigma: f64,
    /// |delta| / combined_sigma.
    pub ratio: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub run_id: String,
    pub started: String,
    pub parameters: Vec<ParamValue>,
}

/// A parameter of one calibration; `null` where not a number (unobservable).
#[derive(Debug, Clone, Serialize)]
pub struct ParamValue {
    pub id: String,
    pub value: Option<f64>,
    pub sigma: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct History {
    pub serial_number: String,
    pub rule: String,
    /// Oldest first.
    pub calibrations: Vec<Calibration>,
    pub moves: Vec<Move>,
    /// Parameter ids and units in table order.
    #[serde(skip)]
    pub columns: Vec<(String, String, String)>,
}

fn num(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Analyse the calibrations of one unit; they are sorted oldest first by
/// `started`, then run id.
pub fn analyse(serial_number: &str, entries: &[HistoryEntry]) -> History {
    let mut sorted: Vec<&HistoryEntry> = entries.iter().collect();
    sorted.sort_by(|a, b| a.started.cmp(&b.started).then_with(|| a.run_id.cmp(&b.run_id)));
    let mut columns: Vec<(String, String, String)> = Vec::new();
    let per: Vec<Vec<Param>> = sorted.iter().map(|e| parameters(&e.result)).collect();
    for ps in &per {
        for p in ps {
            if !columns.iter().any(|(id, _, _)| *id == p.id()) {
                columns.push((p.id(), p.symbol(), p.unit.to_string()));
            }
        }
    }
    let calibrations = sorted
        .iter()
        .zip(&per)
        .map(|(e, ps)| Calibration {
            run_id: e.run_id.clone(),
            started: e.started.clone(),
            parameters: ps
                .iter()
                .map(|p| ParamValue { id: p.id(), value: num(p.value), sigma: num(p.sigma) })
                .collect(),
        })
        .collect();
    let mut moves = Vec::new();
    for (id, _, unit) in &columns {
        let mut prev: Option<(&str, f64, f64)> = None;
        for (e, ps) in sorted.iter().zip(&per) {
            let Some(p) = ps.iter().find(|p| &p.id() == id) else { continue };
            if !(p.value.is_finite() && p.sigma.is_finite()) {
                continue;
            }
            if let Some((from, a, sa)) = prev {
                let delta = p.value - a;
                let combined = sa.hypot(p.sigma);
                if delta.abs() > MOVE_SIGMAS * combined {
                    moves.push(Move {
                        parameter: id.clone(),
                        unit: unit.clone(),
                        from_run: from.to_string(),
                        to_run: e.run_id.clone(),
                        from_value: a,
                        to_value: p.value,
                        delta,
                        combined_sigma: combined,
                        ratio: if combined > 0.0 { delta.abs() / combined } else { f64::INFINITY },
                    });
                }
            }
            prev = Some((&e.run_id, p.value, p.sigma));
        }
    }
    History {
        serial_number: serial_number.to_string(),
        rule: format!("flag |b - a| > {MOVE_SIGMAS} * sqrt(sigma_a^2 + sigma_b^2) between consecutive calibrations"),
        calibrations,
        moves,
        columns,
    }
}

impl History {
    fn moved(&self, id: &str, run: &str) -> bool {
        self.moves.iter().any(|m| m.parameter == id && m.to_run == run)
    }

    /// A plain-text table: one row per calibration, `value±sigma` per
    /// parameter, `*` after a value that moved since the previous calibration.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "Calibrations of {}: {}", self.serial_number, self.calibrations.len());
        for (id, sym, unit) in &self.columns {
            let _ = writeln!(s, "\n{sym} ({id}, {unit})");
            for c in &self.calibrations {
                let Some(pv) = c.parameters.iter().find(|pv| &pv.id == id) else { continue };
                let val = match (pv.value, pv.sigma) {
                    (Some(v), Some(sg)) => {
                        let d = super::document::decimals_for(sg);
                        format!("{v:>14.d$} ± {sg:<12.d$}")
                    }
                    (Some(v), None) => format!("{v:>14}"),
                    _ => format!("{:>14}", "unobservable"),
                };
                let flag = if self.moved(id, &c.run_id) { " * moved" } else { "" };
                let _ = writeln!(s, "  {:<12} {:<26} {val}{flag}", c.run_id, c.started);
            }
        }
        let _ = writeln!(s, "\nRule: {}.", self.rule);
        if self.moves.is_empty() {
            let _ = writeln!(s, "No parameter moved by more than its combined uncertainty.");
        } else {
            let _ = writeln!(s, "{} move(s) flagged:", self.moves.len());
            for m in &self.moves {
                let _ = writeln!(
                    s,
                    "  {} {} -> {}: {:+.6} {} ({:.1} combined sigma)",
                    m.parameter, m.from_run, m.to_run, m.delta, m.unit, m.ratio
                );
            }
        }
        s
    }

    /// The trend plot: one panel per parameter, value with 1-sigma bars per
    /// calibration, flagged moves in red.
    pub fn trend_svg(&self) -> Result<String, crate::svg::DrawError> {
        let panels: Vec<TrendPanel> = self
            .columns
            .iter()
            .map(|(id, sym, unit)| TrendPanel {
                title: sym.clone(),
                unit: unit.clone(),
                points: self
                    .calibrations
                    .iter()
                    .map(|c| {
                        let (v, s) = c
                            .parameters
                            .iter()
                            .find(|pv| &pv.id == id)
                            .map(|pv| (pv.value, pv.sigma))
                            .unwrap_or((None, None));
                        (v, s, self.moved(id, &c.run_id))
                    })
                    .collect(),
            })
            .collect();
        trend_figure(&panels, 3)
    }
}

/// Every run of `serial` with a readable result (`analyse` sorts them).
pub fn stored_entries<S: crate::store::RunHistory + ?Sized>(
    store: &S,
    serial: &str,
) -> anyhow::Result<Vec<HistoryEntry>> {
    let mut entries = Vec::new();
    for s in store.list()?.into_iter().filter(|s| s.serial_number == serial) {
        let rec = store.get(s.id)?;
        let Some(v) = rec.result else { continue };
        match serde_json::from_value(v) {
            Ok(result) => entries.push(HistoryEntry { run_id: s.id.to_string(), started: s.started.clone(), result }),
            Err(e) => tracing::warn!(run = s.id, "stored result unreadable, left out of the history: {e}"),
        }
    }
    Ok(entries)
}
