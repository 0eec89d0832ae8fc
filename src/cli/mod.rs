//! One file per subcommand; each owns its arguments (`Args`) and its `run`.

pub mod ctl;
pub mod daemon;
pub mod decode;
pub mod exit;
pub mod locate;
pub mod noise;
pub mod path;
pub mod progress;
pub mod replay;
pub mod report;
pub mod results;
pub mod run;
pub mod sim;
pub mod source;
pub mod stage1;
pub mod verify;

use std::sync::atomic::{AtomicI8, Ordering};

static VERBOSITY: AtomicI8 = AtomicI8::new(0);

/// The global `-v` / `-q` count (verbose minus quiet), set once by `main`.
pub fn set_verbosity(v: i8) {
    VERBOSITY.store(v, Ordering::Relaxed);
}

/// Verbose minus quiet: 0 by default, negative with `-q`.
pub fn verbosity() -> i8 {
    VERBOSITY.load(Ordering::Relaxed)
}

/// `-q` given: print no result tables, only what went wrong.
pub fn quiet() -> bool {
    verbosity() < 0
}
pub mod store;

pub use crate::text::{printable, printable_text};

/// The width of the terminal on stdout, in columns (`$COLUMNS`, else 80,
/// when it cannot be asked).
pub fn terminal_columns() -> usize {
    let mut ws: libc::winsize = unsafe { std::mem::zeroed() };
    // SAFETY: TIOCGWINSZ writes one winsize into `ws`; fd 1 may be anything.
    let asked = unsafe { libc::ioctl(libc::STDOUT_FILENO, libc::TIOCGWINSZ, &mut ws) } == 0;
    if asked && ws.ws_col > 0 {
        return ws.ws_col as usize;
    }
    std::env::var("COLUMNS").ok().and_then(|c| c.parse().ok()).filter(|&c| c > 0).unwrap_or(80)
}

/// `line` cut to fit `columns - 1` characters (a status line redrawn in
/// place must never wrap: `\r` would clear only its last row).
pub fn fit_line(line: &str, columns: usize) -> std::borrow::Cow<'_, str> {
    let room = columns.saturating_sub(1).max(1);
    if line.chars().count() <= room {
        return std::borrow::Cow::Borrowed(line);
    }
    let mut cut: String = line.chars().take(room.saturating_sub(1)).collect();
    cut.push('~');
    std::borrow::Cow::Owned(cut)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_status_line_fits_its_terminal() {
        assert_eq!(super::fit_line("short", 80), "short");
        let long = "x".repeat(130);
        let fitted = super::fit_line(&long, 80);
        assert_eq!(fitted.chars().count(), 79);
        assert!(fitted.ends_with('~'));
    }
}
