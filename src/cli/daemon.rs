//! `station daemon`: the station under systemd, controlled over the socket.

use std::path::PathBuf;
use std::process::ExitCode;

use tokio_util::sync::CancellationToken;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = super::locate::load_config(args.config.as_deref())?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        let shutdown = CancellationToken::new();
        super::run::on_signals(shutdown.clone())?;
        crate::daemon::serve(cfg, shutdown).await?;
        Ok(ExitCode::SUCCESS)
    })
}
