//! One table of exit codes for every command (README, "Exit codes").

use crate::control::RunResult;

/// Done; for a calibration, completed and within its spec.
pub const SUCCESS: u8 = 0;
/// Something went wrong (a device, a file, the store, a failed run): the
/// message says what.
pub const ERROR: u8 = 1;
/// A bad command line (clap's own code) or a bad config.
pub const USAGE: u8 = 2;
/// The calibration completed but is out of its `[spec]` (run, replay,
/// report, `ctl watch --until-done`).
pub const OUT_OF_SPEC: u8 = 3;
/// The run was aborted (`station ctl abort`).
pub const ABORTED: u8 = 4;
/// SIGINT or SIGTERM stopped the run safely (128 + SIGINT, as shells do).
pub const INTERRUPTED: u8 = 130;

/// A calibration's code from its `[spec]` failures, printed on stderr.
pub fn of_spec(failures: &[String]) -> u8 {
    if failures.is_empty() {
        SUCCESS
    } else {
        eprintln!("out of spec ([spec]): {}", failures.join(", "));
        OUT_OF_SPEC
    }
}

/// The exit code that tells a run's outcome.
pub fn of_run(r: &RunResult) -> u8 {
    match r.status.as_str() {
        "completed" if r.spec_failures.is_empty() => SUCCESS,
        "completed" => OUT_OF_SPEC,
        "aborted" => ABORTED,
        "interrupted" => INTERRUPTED,
        _ => ERROR,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(status: &str, spec_failures: &[&str]) -> RunResult {
        RunResult {
            run: 1,
            status: status.into(),
            reason: None,
            result_path: None,
            capture_path: None,
            spec_failures: spec_failures.iter().map(|s| s.to_string()).collect(),
            result: None,
        }
    }

    #[test]
    fn every_outcome_has_its_own_code() {
        let codes = [
            of_run(&run("completed", &[])),
            of_run(&run("completed", &["bx FAIL (value)"])),
            of_run(&run("failed", &[])),
            of_run(&run("aborted", &[])),
            of_run(&run("interrupted", &[])),
        ];
        assert_eq!(codes, [SUCCESS, OUT_OF_SPEC, ERROR, ABORTED, INTERRUPTED]);
        let mut all = vec![SUCCESS, ERROR, USAGE, OUT_OF_SPEC, ABORTED, INTERRUPTED];
        all.dedup();
        assert_eq!(all.len(), 6);
    }
}
