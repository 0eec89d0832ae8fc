//! The export formats by name (`--format json|csv|comp`) and the one call
//! that renders a result in one.

use std::fmt;
use std::str::FromStr;

use super::comp::compensation_file;
use super::csv::to_csv;
use super::error::ExportError;
use crate::result::CalibrationResult;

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
