//! The built `station` binary as the command-line tests drive it: the
//! command, its output checked, a config written under the test's directory
//! (its store there too) and a simulated capture.
// Each test binary that includes this module uses part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_station"))
}

/// The standard output of a command that must have succeeded (`what` names
/// it when it did not, with its standard error).
pub fn ok(o: Output, what: &str) -> String {
    assert!(o.status.success(), "{what}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

/// `dir/name`: the TOML `body` with a `[store]` under `dir`.
pub fn config(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    let text =
        format!("{body}\n[store]\nresults_dir = \"{0}/results\"\ndatabase = \"{0}/station.db\"\n", dir.display());
    std::fs::write(&p, text).unwrap();
    p
}

/// `station sim --config cfg --out out`.
pub fn sim(cfg: &Path, out: &Path) {
    ok(station().arg("sim").arg("--config").arg(cfg).arg("--out").arg(out).output().unwrap(), "sim");
}
