//! `station sim`: the simulated station: offline captures and mock devices.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`station sim` is not built yet")
}
