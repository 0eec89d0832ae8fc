//! What can go wrong exporting a result or reading an export back.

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
