//! The progress display of `run`, `replay`, `sim` and `path check`: on a
//! terminal, an indicatif bar redrawn in place, one line when it fits and a
//! second line (the sigmas) when it does not, each cut to the terminal's
//! width so that nothing ever wraps; elsewhere (a pipe, a log file, the
//! journal) nothing from here but [`PlainLines`], a plain line every few
//! seconds.

use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Columns of the bar itself.
const BAR_COLUMNS: usize = 20;
/// Bar positions: the fraction in thousandths.
const BAR_LENGTH: u64 = 1000;
/// Redraws per second at most (a run's progress comes at ~10 Hz, a replay's far faster).
const REFRESH_HZ: u8 = 8;

/// The progress bar on stdout, drawn only when stdout is a terminal.
pub struct StatusBar {
    bar: ProgressBar,
}

impl StatusBar {
    /// A bar on stdout if it is a terminal, else one that draws nothing.
    pub fn stdout() -> Self {
        use std::io::IsTerminal;
        let target = if std::io::stdout().is_terminal() {
            ProgressDrawTarget::stdout_with_hz(REFRESH_HZ)
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(BAR_LENGTH), target);
        let style = ProgressStyle::with_template(&format!("{{bar:{BAR_COLUMNS}}} {{msg}}"))
            .expect("a valid template")
            .progress_chars("#>-");
        bar.set_style(style);
        StatusBar { bar }
    }

    /// Whether anything is drawn (stdout is a terminal).
    pub fn is_drawn(&self) -> bool {
        !self.bar.is_hidden()
    }

    /// Show `fraction` (0..1) with `status` (step, activity, time left) and
    /// `detail` (the sigmas; may be empty), fitted to the terminal as it is now.
    pub fn set(&self, fraction: f64, status: &str, detail: &str) {
        if !self.is_drawn() {
            return;
        }
        let pos = (fraction.clamp(0.0, 1.0) * BAR_LENGTH as f64).round() as u64;
        self.bar.set_position(pos);
        self.bar.set_message(layout(status, detail, super::terminal_columns()));
    }

    /// Print `line` above the bar (a prompt, a warning), the bar redrawn below it.
    pub fn println(&self, line: &str) {
        if self.is_drawn() {
            self.bar.println(line);
        } else {
            println!("{line}");
        }
    }

    /// Remove the bar (before the result is printed where it was).
    pub fn clear(&self) {
        self.bar.finish_and_clear();
    }
}

impl Drop for StatusBar {
    fn drop(&mut self) {
        if !self.bar.is_finished() {
            self.bar.finish_and_clear();
        }
    }
}

/// The message after the bar for a terminal of `columns`: `status | detail`
/// on one line when it fits, else `detail` on a second line; every line at
/// most `columns - 1` wide (a line that fills the last column wraps on some
/// terminals).
pub fn layout(status: &str, detail: &str, columns: usize) -> String {
    let first_room = columns.saturating_sub(BAR_COLUMNS + 1);
    if detail.is_empty() {
        return super::fit_line(status, first_room).into_owned();
    }
    let one = format!("{status} | {detail}");
    if one.chars().count() < first_room {
        return one;
    }
    format!("{}\n{}", super::fit_line(status, first_room), super::fit_line(detail, columns))
}

/// The non-terminal form: a plain line when what is being done changes, and
/// otherwise at most one every `every`.
pub struct PlainLines {
    every: Duration,
    last: Option<(Instant, String)>,
}

impl PlainLines {
    pub fn every(every: Duration) -> Self {
        PlainLines { every, last: None }
    }

    /// Whether a line with activity `key` is due now.
    pub fn due(&mut self, key: &str) -> bool {
        let now = Instant::now();
        let due = match &self.last {
            None => true,
            Some((t, k)) => k != key || now.duration_since(*t) >= self.every,
        };
        if due {
            self.last = Some((now, key.to_string()));
        }
        due
    }
}

/// `m:ss` of a duration in seconds (negative shown as 0).
pub fn minutes_seconds(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}", s / 60, s % 60)
}

/// The status of a computation over IMU time: `what pass/passes pct% | t of total | m:ss left`.
pub fn over_imu_time(what: &str, done_s: f64, total_s: f64, started: Instant) -> (f64, String) {
    let fraction = if total_s > 0.0 { (done_s / total_s).clamp(0.0, 1.0) } else { 0.0 };
    let wall = started.elapsed().as_secs_f64();
    let left = if fraction > 0.01 { wall * (1.0 - fraction) / fraction } else { f64::NAN };
    let left = if left.is_finite() { format!("{} left", minutes_seconds(left)) } else { "-:-- left".into() };
    (fraction, format!("{what} {:>3.0}% | {left}", fraction * 100.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sigmas_go_on_a_second_line_only_when_one_line_would_not_fit() {
        let status = "step 3/16  42% | turn inner +720 deg | 12:34 left | lost 0";
        let detail = "1-sigma bias 0.0053 deg/h, sf 0.13 ppm, mis 0.20 arcsec";
        let wide = layout(status, detail, 200);
        assert_eq!(wide.lines().count(), 1, "{wide}");
        let narrow = layout(status, detail, 80);
        let lines: Vec<&str> = narrow.lines().collect();
        assert_eq!(lines.len(), 2, "{narrow}");
        assert!(lines[0].chars().count() + BAR_COLUMNS + 1 < 80, "{narrow}");
        assert!(lines[1].chars().count() < 80, "{narrow}");
        let tiny = layout(status, detail, 40);
        assert!(tiny.lines().all(|l| l.chars().count() < 40), "{tiny}");
        assert_eq!(layout(status, "", 80).lines().count(), 1);
    }

    #[test]
    fn plain_lines_come_on_a_change_or_after_the_interval() {
        let mut p = PlainLines::every(Duration::from_secs(3600));
        assert!(p.due("dwell"));
        assert!(!p.due("dwell"));
        assert!(p.due("turn"));
        let mut q = PlainLines::every(Duration::ZERO);
        assert!(q.due("dwell") && q.due("dwell"));
    }
}
