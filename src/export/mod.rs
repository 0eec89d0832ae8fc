//! Exports of a result: the result file (`json`, docs/icd.md section 5), one row per parameter
//! (`csv`), and the compensation file for the unit's navigation computer
//! (`comp`, format `station.comp/1`, or `station.comp/2` for an
//! extended-model result; see docs/compensation.md). Each has a
//! reader too, so that tests (and outside Rust tools) read them back.

mod comp;
mod csv;

use std::fmt;
use std::str::FromStr;

use crate::result::CalibrationResult;

pub use comp::{
    compensation_file, AccelExtendedTerms, Compensation, IncrementCompensator, Triad, COMP_FORMAT, COMP_FORMAT_2,
};
pub use csv::{parse_csv, to_csv, CsvRow, CSV_HEADER};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the result has no {0} block: nothing to export for it")]
    Missing(&'static str),
    #[error("the {triad} matrix I + dK + M is singular (values far outside any real unit): check the result file")]
    Singular { triad: &'static str },
    #[error("no compensation file: the result has no number for {0} (the path left it unobservable); calibrate on a path that excites it")]
    Unobservable(String),
    #[error("line {line}: {reason}")]
    Parse { line: usize, reason: String },
    #[error("unknown export format '{0}': use json, csv or comp")]
    UnknownFormat(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Json,
    Csv,
    Comp,
}

impl FromStr for Format {
    type Err = ExportError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "json" => Ok(Format::Json),
            "csv" => Ok(Format::Csv),
            "comp" => Ok(Format::Comp),
            other => Err(ExportError::UnknownFormat(other.to_string())),
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Json => "json",
            Format::Csv => "csv",
            Format::Comp => "comp",
        })
    }
}

/// The export as text. Deterministic: the same result gives the same bytes.
pub fn export(result: &CalibrationResult, format: Format) -> Result<String, ExportError> {
    match format {
        Format::Json => Ok(result.to_json_pretty()),
        Format::Csv => Ok(to_csv(result)),
        Format::Comp => compensation_file(result),
    }
}
