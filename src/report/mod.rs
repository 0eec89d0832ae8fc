//! What the user takes away: reports, exports, history.

mod config;

pub use config::SpecConfig;
