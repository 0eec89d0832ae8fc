//! One row per parameter: `group,name,key,value,sigma,unit`.
//!
//! Numbers are written in Rust's shortest round-trip form, so reading the
//! file back gives the result's values bit for bit. A value that is not a
//! number (unobservable) is an empty field.

use crate::report::params::parameters;
use crate::result::CalibrationResult;

use super::error::ExportError;

pub const CSV_HEADER: &str = "group,name,key,value,sigma,unit";

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

pub fn to_csv(result: &CalibrationResult) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for p in parameters(result) {
        s.push_str(&format!(
            "{},{},{},{},{},{}\n",
            p.group.key(),
            p.kind.key(),
            p.key,
            num(p.value),
            num(p.sigma),
            p.unit
        ));
    }
    s
}

#[derive(Debug, Clone, PartialEq)]
pub struct CsvRow {
    pub group: String,
    pub name: String,
    pub key: String,
    /// `None` for an empty field.
    pub value: Option<f64>,
    pub sigma: Option<f64>,
    pub unit: String,
}

/// Read a CSV written by [`to_csv`] (no quoting: no field contains a comma).
pub fn parse_csv(text: &str) -> Result<Vec<CsvRow>, ExportError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == CSV_HEADER => {}
        _ => return Err(ExportError::Parse { line: 1, reason: format!("expected the header '{CSV_HEADER}'") }),
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 {
            return Err(ExportError::Parse { line: i + 1, reason: format!("{} fields, expected 6", f.len()) });
        }
        let n = |s: &str| -> Result<Option<f64>, ExportError> {
            if s.is_empty() {
                Ok(None)
            } else {
                s.parse()
                    .map(Some)
                    .map_err(|_| ExportError::Parse { line: i + 1, reason: format!("'{s}' is not a number") })
            }
        };
        rows.push(CsvRow {
            group: f[0].to_string(),
            name: f[1].to_string(),
            key: f[2].to_string(),
            value: n(f[3])?,
            sigma: n(f[4])?,
            unit: f[5].to_string(),
        });
    }
    Ok(rows)
}
