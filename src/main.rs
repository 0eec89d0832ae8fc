//! `station`: the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

use station::cli;

#[derive(Parser)]
#[command(
    name = "station",
    version,
    about = "Calibration station for dithered-RLG IMUs",
    after_help = "Examples:\n  station run                          a full calibration on the simulated station (station.toml)\n  station replay run.bin --out r.json  the engine over a capture\n  station results list                 the stored runs\n  station report 1                     the certificate of run 1\n  station -v run                       the same with debug logs (-vv: trace; -q: warnings only)"
)]
struct Cli {
    /// More log output: -v debug, -vv trace (RUST_LOG, when set, decides instead).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Less output: -q prints no result tables and only warnings and errors, -qq only errors.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    quiet: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Configuration commands.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Decode a capture and print its integrity counters.
    Decode(cli::decode::Args),
    /// The simulated station: offline captures and mock devices.
    Sim(cli::sim::Args),
    /// Run the engine over a capture and write the result.
    Replay(cli::replay::Args),
    /// The whole calibration in the foreground.
    Run(cli::run::Args),
    /// The station under systemd, controlled over the control socket.
    Daemon(cli::daemon::Args),
    /// Talk to a running station over its control socket.
    Ctl(cli::ctl::Args),
    /// The run history: list, show, export, history.
    Results(cli::results::Args),
    /// The calibration certificate of a run (HTML and Markdown).
    Report(cli::report::Args),
    /// Check a path before it is run.
    Path(cli::path::Args),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Print the man page (station.1), or write one per command into --out DIR.
    Man {
        /// A directory for station.1 and station-COMMAND.1 pages.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The run store: check it, migrate a SQLite history into the shared store.
    Store(cli::store::Args),
    /// The unit's noise (Allan deviation, IEEE 952 terms) from a capture's still stretches.
    Noise(cli::noise::Args),
    /// The navigation acceptance test: align and navigate a static capture with a compensation file.
    Verify(cli::verify::Args),
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate a config and print it fully defaulted (or the errors).
    Check {
        /// The config file (default: $STATION_CONFIG, ./station.toml, /etc/station/station.toml).
        file: Option<PathBuf>,
    },
}

/// One malloc arena for the whole process, set before any thread starts.
/// glibc gives threads their own arenas (up to 8 a core); the final passes
/// of each run ran on whichever blocking-pool thread was free and left
/// their freed memory scattered over several arenas, so the daemon's RSS
/// crept up run after run (examples/soak.rs; the README, "Memory").
/// The station allocates little at its live rate: one arena's lock costs nothing measurable.
fn one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called before any
    // other thread exists.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

fn main() -> ExitCode {
    one_malloc_arena();
    let cli = Cli::parse();
    let verbosity = i8::try_from(cli.verbose).unwrap_or(i8::MAX) - i8::try_from(cli.quiet).unwrap_or(i8::MAX);
    cli::set_verbosity(verbosity);
    station::logging::init();
    if !cli.command.serves_sockets() {
        quiet_on_closed_stdout();
    }
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            // A config that cannot be used is the user's to fix, like a bad flag.
            let config = e.chain().any(|c| c.downcast_ref::<station::config::ConfigError>().is_some());
            ExitCode::from(if config { cli::exit::USAGE } else { cli::exit::ERROR })
        }
    }
}

/// The error and its causes, each said once: a typed error that names its
/// source in its own text is not followed by the source again.
fn error_chain(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

impl Command {
    /// `run`, `daemon` and `sim serve` write to control-socket clients and
    /// device ptys that may close under them: a closed peer must be an
    /// error they handle (Rust's default), never a signal that kills a run.
    fn serves_sockets(&self) -> bool {
        matches!(self, Command::Run(_) | Command::Daemon(_)) || matches!(self, Command::Sim(a) if a.command.is_some())
    }
}

/// A command whose output is piped into `head` ends quietly when the pipe
/// closes (the default action of SIGPIPE, as for any Unix tool) instead of
/// panicking in `println!` with exit code 101.
fn quiet_on_closed_stdout() {
    // SAFETY: called once at start-up, before any thread is spawned;
    // restores the default disposition of one signal.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Config { command: ConfigCommand::Check { file } } => {
            // The config as the station would use it: found, checked, its paths resolved.
            let (cfg, found) = cli::locate::load_located(file.as_deref())?;
            eprintln!("# {}", found.describe());
            print!("{}", cfg.to_toml());
            let text = found.path().and_then(|p| std::fs::read_to_string(p).ok());
            let (_, why) = station::path::filter_model_choice(text.as_deref());
            println!("# filter.model = \"{}\": {why}", cfg.filter.model.name());
            if cfg.station.name.is_none() {
                println!("# station.name defaults to the host name: {}", cfg.station.resolved_name());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Decode(args) => cli::decode::run(args),
        Command::Sim(args) => cli::sim::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Daemon(args) => cli::daemon::run(args),
        Command::Ctl(args) => cli::ctl::run(args),
        Command::Results(args) => cli::results::run(args),
        Command::Report(args) => cli::report::run(args),
        Command::Path(args) => cli::path::run(args),
        Command::Completions { shell } => {
            clap_complete::generate(shell, &mut Cli::command(), "station", &mut std::io::stdout());
            Ok(ExitCode::SUCCESS)
        }
        Command::Man { out } => man(out),
        Command::Store(args) => cli::store::run(args),
        Command::Noise(args) => cli::noise::run(args),
        Command::Verify(args) => cli::verify::run(args),
    }
}

/// The man pages from the same definitions as `--help`.
fn man(out: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    use anyhow::Context;
    let cmd = Cli::command();
    let Some(dir) = out else {
        clap_mangen::Man::new(cmd).render(&mut std::io::stdout())?;
        return Ok(ExitCode::SUCCESS);
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let write = |name: String, cmd: clap::Command| -> anyhow::Result<()> {
        let path = dir.join(format!("{name}.1"));
        let mut buf = Vec::new();
        clap_mangen::Man::new(cmd).render(&mut buf)?;
        std::fs::write(&path, buf).with_context(|| format!("cannot write {}", path.display()))
    };
    for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
        write(format!("station-{}", sub.get_name()), sub.clone().name(format!("station-{}", sub.get_name())))?;
    }
    write("station".into(), cmd)?;
    eprintln!("man pages written to {} (man -l {}/station.1)", dir.display(), dir.display());
    Ok(ExitCode::SUCCESS)
}
