//! What the user takes away: the calibration certificate (HTML and
//! Markdown, with SVG plots), the convergence history recorded during a run,
//! pass/fail against the `[spec]` limits, and a unit's calibration history.
//! Exports (json, csv, compensation file) are in [`crate::export`].

pub mod config;
pub mod convergence;
mod document;
pub mod history;
pub mod params;
pub mod plots;

pub use config::{Limit, SpecConfig, Verdict};
pub use convergence::{with_noise, Convergence, ConvergenceRecorder};
pub use document::{
    assess, compensation_objections, decimals_for, render, render_with, spec_failures, Figure, ParamRow, Report,
    ReportError, RunMeta,
};
pub use history::{analyse, History, HistoryEntry, MOVE_SIGMAS};
