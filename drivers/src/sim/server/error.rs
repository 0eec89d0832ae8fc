//! Why the simulated devices could not be served.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot create a pty for the {what}: {source}")]
    Pty { what: &'static str, source: std::io::Error },
    #[error("cannot listen for the simulated table on {address}: {source} (is another station sim serving there? choose another table.address or --table-address)")]
    Listen { address: String, source: std::io::Error },
    #[error("cannot make the link {path}: {source}")]
    Link { path: PathBuf, source: std::io::Error },
    #[error("the simulated table has no {0} here (table.kind = \"none\" serves an operator)")]
    NoTable(&'static str),
}
