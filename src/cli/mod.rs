//! One file per subcommand; each owns its arguments (`Args`) and its `run`.

pub mod ctl;
pub mod daemon;
pub mod decode;
pub mod path;
pub mod replay;
pub mod report;
pub mod results;
pub mod run;
pub mod sim;
