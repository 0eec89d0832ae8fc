//! `station ctl`: the control-socket client.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use super::exit;
use crate::control::client::Client;
use crate::control::{Message, Request, RunMode, StartRequest, UnitRequest};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The control socket (default: control.socket from the config).
    #[arg(long, global = true)]
    pub socket: Option<PathBuf>,
    #[arg(long, global = true, help = crate::cli::locate::CONFIG_HELP)]
    pub config: Option<PathBuf>,
    /// Print the raw protocol objects (JSON lines).
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// The station's state, run and progress.
    Status,
    /// The last run's full result (JSON, docs/icd.md section 5), as the daemon holds it.
    Result {
        /// Refuse unless the last run is this one.
        #[arg(long)]
        run: Option<i64>,
    },
    /// Follow prompts, progress, estimates and results (a progress bar in a terminal).
    Watch {
        /// Exit after the next run result.
        #[arg(long)]
        until_done: bool,
    },
    /// Start a run.
    Start {
        #[arg(long, value_enum, default_value = "gyro")]
        stage: super::run::StageArg,
        #[arg(long, value_enum)]
        mode: Option<super::run::ModeArg>,
        /// The unit's serial number (default: imu.serial_number of the daemon's config).
        #[arg(long)]
        serial: Option<String>,
        #[arg(long)]
        model: Option<String>,
        /// Who runs it: stored with the run and printed on the certificate.
        #[arg(long, value_name = "NAME")]
        operator: Option<String>,
    },
    /// The operator has done what the prompt asked.
    Confirm,
    /// Stop the run (the table is stopped safely; the capture is kept).
    Abort {
        #[arg(long)]
        reason: Option<String>,
    },
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let socket = match &args.socket {
        Some(s) => s.clone(),
        None => super::locate::load_config(args.config.as_deref())?.control.socket,
    };
    let mut client = Client::connect(&socket)?;
    let req = match &args.command {
        Command::Status => Request::Status,
        Command::Result { run } => Request::Result { run: *run },
        Command::Watch { .. } => Request::Watch,
        Command::Start { stage, mode, serial, model, operator } => Request::Start(StartRequest {
            operator: operator.clone(),
            unit: (serial.is_some() || model.is_some())
                .then(|| UnitRequest { model: model.clone(), serial_number: serial.clone() }),
            stage: stage.stage(),
            mode: mode.map(|m| match m {
                super::run::ModeArg::Table => RunMode::Table,
                super::run::ModeArg::Operator => RunMode::Operator,
                super::run::ModeArg::Mixed => RunMode::Mixed,
            }),
        }),
        Command::Confirm => Request::Confirm,
        Command::Abort { reason } => Request::Abort { reason: reason.clone() },
    };
    let reply = client.call(&req)?;
    if let Command::Watch { until_done } = args.command {
        return watch(&mut client, reply, until_done, args.json);
    }
    match (&args.command, &reply) {
        (_, _) if args.json => print!("{}", reply.to_line()),
        // The result file's own format, for `> result.json`.
        (Command::Result { .. }, Message::Result(r)) => match &r.result {
            Some(result) => print!("{}", result.to_json_pretty()),
            None => print_message(&reply, false),
        },
        _ => print_message(&reply, false),
    }
    Ok(match reply {
        Message::Error(_) => ExitCode::from(exit::ERROR),
        _ => ExitCode::SUCCESS,
    })
}

fn watch(client: &mut Client, first: Message, until_done: bool, json: bool) -> anyhow::Result<ExitCode> {
    let tty = std::io::stdout().is_terminal() && !json;
    let mut msg = first;
    loop {
        if tty {
            print_message(&msg, true);
        } else {
            // A closed pipe (`| head`) ends the watch quietly.
            let mut out = std::io::stdout().lock();
            if out.write_all(msg.to_line().as_bytes()).and_then(|()| out.flush()).is_err() {
                return Ok(ExitCode::SUCCESS);
            }
        }
        let _ = std::io::stdout().flush();
        if let (true, Message::Result(r)) = (until_done, &msg) {
            if tty {
                println!();
            }
            // The run's outcome is the watch's: a script can wait on it.
            return Ok(ExitCode::from(exit::of_run(r)));
        }
        msg = match client.recv() {
            Ok(m) => m,
            Err(crate::control::client::ClientError::Closed) => {
                if tty {
                    println!();
                }
                eprintln!("the station closed the connection");
                // Waiting for an outcome that never came is no success.
                return Ok(ExitCode::from(if until_done { exit::ERROR } else { exit::SUCCESS }));
            }
            Err(e) => return Err(e.into()),
        };
    }
}

fn bar(fraction: f64, width: usize) -> String {
    let n = ((fraction.clamp(0.0, 1.0)) * width as f64).round() as usize;
    format!("[{}{}]", "#".repeat(n), ".".repeat(width - n))
}

fn print_message(msg: &Message, live: bool) {
    let clear = if live { "\r\x1b[2K" } else { "" };
    match msg {
        Message::Status(s) => {
            let mut line = format!("state: {:?}", s.state).to_lowercase();
            if let Some(r) = s.run {
                line.push_str(&format!(", run {r}"));
            }
            if let Some(sn) = &s.serial_number {
                line.push_str(&format!(", unit {}", super::printable(sn)));
            }
            if let Some(p) = &s.progress {
                line.push_str(&format!(", {}", super::run::progress_line(p, "")));
            }
            println!("{clear}{line}");
            if let Some(p) = &s.prompt {
                println!(">>> {}", p.text);
            }
            if let Some(st) = &s.store {
                if st.queued > 0 || st.server_error.is_some() {
                    let why = st.server_error.as_deref().map(|e| format!(" (server away: {})", super::printable(e)));
                    println!(
                        "store: {}, {} record(s) in the local queue{}",
                        st.kind,
                        st.queued,
                        why.unwrap_or_default()
                    );
                }
            }
            if let Some(l) = &s.last {
                println!(
                    "last run {}: {}{}",
                    l.run,
                    l.status,
                    l.reason.as_deref().map(|r| format!(": {}", super::printable(r))).unwrap_or_default()
                );
            }
        }
        Message::Progress(p) if live => {
            let line = format!("{} {}", bar(p.fraction, 30), super::run::progress_line(p, ""));
            print!("{clear}{}", super::fit_line(&line, super::terminal_columns()));
        }
        Message::Progress(p) => println!("{}", super::run::progress_line(p, "")),
        Message::Estimate(e) if live => {
            let line = format!("1-sigma at t = {:.0} s: {}", e.t_s, super::run::sigma_summary(&e.estimate));
            print!("{clear}{}", super::fit_line(&line, super::terminal_columns()));
        }
        Message::Estimate(e) => println!("1-sigma at t = {:.0} s: {}", e.t_s, super::run::sigma_summary(&e.estimate)),
        Message::Prompt(p) => {
            println!("{clear}>>> {}{}", p.text, if p.confirm { "  (station ctl confirm)" } else { "" })
        }
        Message::Result(r) => {
            println!(
                "{clear}run {}: {}{}",
                r.run,
                r.status,
                r.reason.as_deref().map(|x| format!(": {}", super::printable(x))).unwrap_or_default()
            );
            if !r.spec_failures.is_empty() {
                println!("out of spec ([spec]): {}", r.spec_failures.join(", "));
            }
            if let Some(p) = &r.result_path {
                println!("result file: {p}");
            }
        }
        Message::Warning(e) => println!("{clear}warning: {}", super::printable(&e.message)),
        Message::Error(e) => println!("{clear}error: {}", super::printable(&e.message)),
        Message::Version(v) => println!("station {} (control protocol {}.{})", v.release, v.proto_major, v.proto_minor),
    }
}
