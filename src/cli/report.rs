//! `station report`: the calibration certificate of a run (HTML and Markdown).

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`station report` is not built yet")
}
