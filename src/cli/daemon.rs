//! `station daemon`: the station under systemd, controlled over the socket.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`station daemon` is not built yet")
}
