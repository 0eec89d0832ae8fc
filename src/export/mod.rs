//! Exports of a result: the result file (`json`, docs/icd.md section 5), one row per parameter
//! (`csv`), and the compensation file for the unit's navigation computer
//! (`comp`, format `station.comp/1`, or `station.comp/2` for an
//! extended-model result; see docs/compensation.md). Each has a
//! reader too, so that tests (and outside Rust tools) read them back.

mod comp;
mod csv;
mod error;
mod format;

pub use comp::{
    compensation_file, AccelExtendedTerms, Compensation, IncrementCompensator, Triad, COMP_FORMAT, COMP_FORMAT_2,
};
pub use csv::{parse_csv, to_csv, CsvRow, CSV_HEADER};
pub use error::ExportError;
pub use format::{export, Format};
