//! Where the log goes, chosen once at start-up from what stderr is:
//!
//! - **the journal** (systemd connected stderr to journald: `JOURNAL_STREAM`
//!   names stderr's device and inode, as systemd.exec(5) documents):
//!   structured entries over journald's native socket (tracing-journald),
//!   with `PRIORITY` from the level and the event's fields as
//!   `STATION_<FIELD>` (`journalctl -t station STATION_RUN=12`). If that
//!   socket cannot be opened, plain lines on stderr with no timestamp
//!   (journald stamps each line) and a `<N>` syslog priority prefix, which
//!   journald reads as the entry's priority (sd-daemon(3));
//! - **a terminal**: the usual coloured lines, unless `NO_COLOR` is set;
//! - **anything else** (a pipe, a file): the usual lines with no ANSI escape.
//!
//! The filter is `RUST_LOG` in every case, else `info`, or a step per
//! global `-v` (debug, trace) or `-q` (warn, error).

use std::ffi::OsStr;
use std::fmt;
use std::io::IsTerminal;
use std::os::fd::AsFd;
use std::os::unix::fs::MetadataExt;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::{Format, Full, Writer};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::EnvFilter;

/// The journal's `SYSLOG_IDENTIFIER` (`journalctl -t station`).
pub const SYSLOG_IDENTIFIER: &str = "station";
/// The prefix of the event's own fields in a journal entry.
pub const FIELD_PREFIX: &str = "STATION";

/// Install the global subscriber. Call once, first thing in `main`.
pub fn init() {
    if stderr_is_journal() {
        match tracing_journald::layer() {
            Ok(journal) => {
                let journal = journal
                    .with_syslog_identifier(SYSLOG_IDENTIFIER.into())
                    .with_field_prefix(Some(FIELD_PREFIX.into()));
                tracing_subscriber::registry().with(filter()).with(journal).init();
            }
            Err(e) => {
                let lines = tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(false)
                    .event_format(JournalLines::default());
                tracing_subscriber::registry().with(filter()).with(lines).init();
                tracing::warn!("journald socket unavailable ({e}): logging plain lines to stderr");
            }
        }
        return;
    }
    let ansi = use_colour(std::io::stderr().is_terminal(), std::env::var_os("NO_COLOR").as_deref());
    tracing_subscriber::fmt().with_env_filter(filter()).with_writer(std::io::stderr).with_ansi(ansi).init();
}

fn filter() -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| default_level(crate::cli::verbosity()).into())
}

/// The level without `RUST_LOG`: `info`, one step per `-v` (debug, trace)
/// or `-q` (warn, error).
pub fn default_level(verbosity: i8) -> &'static str {
    match verbosity {
        i8::MIN..=-2 => "error",
        -1 => "warn",
        0 => "info",
        1 => "debug",
        _ => "trace",
    }
}

/// Colour on a terminal only, and not when `NO_COLOR` is set to anything
/// but the empty string (no-color.org).
pub fn use_colour(stderr_is_terminal: bool, no_color: Option<&OsStr>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Whether `JOURNAL_STREAM` names stderr: systemd sets it to
/// `DEVICE:INODE` (decimal) of the stream it connected stdout/stderr to;
/// a process whose stderr was redirected since (a shell `2>file`, a child
/// with its own pipe) inherits the variable but not the stream.
fn stderr_is_journal() -> bool {
    let Some(value) = std::env::var_os("JOURNAL_STREAM") else { return false };
    let Some(value) = value.to_str() else { return false };
    match stderr_dev_ino() {
        Some((dev, ino)) => journal_stream_matches(value, dev, ino),
        None => false,
    }
}

/// stderr's device and inode (fstat(2) on fd 2).
fn stderr_dev_ino() -> Option<(u64, u64)> {
    let fd = std::io::stderr().as_fd().try_clone_to_owned().ok()?;
    let meta = std::fs::File::from(fd).metadata().ok()?;
    Some((meta.dev(), meta.ino()))
}

/// `value` (a `JOURNAL_STREAM`) is exactly `DEV:INODE` in decimal for this
/// device and inode.
pub fn journal_stream_matches(value: &str, dev: u64, ino: u64) -> bool {
    let Some((d, i)) = value.split_once(':') else { return false };
    let number =
        |s: &str| (!s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())).then(|| s.parse::<u64>().ok()).flatten();
    number(d) == Some(dev) && number(i) == Some(ino)
}

/// The syslog priority of a level, as tracing-journald maps it: ERROR 3
/// (err), WARN 4 (warning), INFO 5 (notice), DEBUG 6 (info), TRACE 7 (debug).
pub fn syslog_priority(level: Level) -> u8 {
    match level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 5,
        Level::DEBUG => 6,
        Level::TRACE => 7,
    }
}

/// A line for journald's stream: `<N>`, then the usual line without its
/// timestamp and without colour.
struct JournalLines {
    line: Format<Full, ()>,
}

impl Default for JournalLines {
    fn default() -> Self {
        Self { line: tracing_subscriber::fmt::format().without_time().with_ansi(false) }
    }
}

impl<S, N> FormatEvent<S, N> for JournalLines
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(&self, ctx: &FmtContext<'_, S, N>, mut writer: Writer<'_>, event: &Event<'_>) -> fmt::Result {
        write!(writer, "<{}>", syslog_priority(*event.metadata().level()))?;
        self.line.format_event(ctx, writer, event)
    }
}
