//! What every command promises a script (README, "Exit codes" and "Finding
//! the config"): one table of exit codes, one search for the config, and
//! nothing from outside reaching the terminal as control characters.

use std::path::Path;
use std::process::{Command, Output};

use station::cli::exit;
use station::store::{NewRun, Store};

fn station(dir: &Path, env: &[(&str, &str)], args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_station"));
    c.current_dir(dir).args(args).env_remove("STATION_CONFIG").env_remove("STATE_DIRECTORY").env_remove("RUST_LOG");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run station")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn the_config_is_found_by_flag_env_or_working_directory_and_its_paths_follow_it() {
    let dir = tempfile::tempdir().unwrap();
    let lab = dir.path().join("lab");
    std::fs::create_dir(&lab).unwrap();
    std::fs::write(lab.join("bench.toml"), "[store]\ndatabase = \"db/runs.db\"\n").unwrap();
    let cwd = dir.path().join("elsewhere");
    std::fs::create_dir(&cwd).unwrap();

    let by_env = lab.join("bench.toml");
    let out = station(&cwd, &[("STATION_CONFIG", by_env.to_str().unwrap())], &["config", "check"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("$STATION_CONFIG"), "{}", text(&out.stderr));
    let printed = text(&out.stdout);
    // Relative paths in the file are the file's, not the working directory's.
    assert!(printed.contains(&format!("database = \"{}\"", lab.join("db/runs.db").display())), "{printed}");
    assert!(printed.contains(&format!("dir = \"{}\"", lab.join("var/captures").display())), "{printed}");

    // Under systemd the data goes to the state directory.
    let state = dir.path().join("state");
    let out = station(
        &cwd,
        &[("STATION_CONFIG", by_env.to_str().unwrap()), ("STATE_DIRECTORY", state.to_str().unwrap())],
        &["config", "check"],
    );
    assert!(text(&out.stdout).contains(&format!("database = \"{}\"", state.join("db/runs.db").display())));

    // A flag wins over the variable; a local station.toml keeps its paths as written.
    std::fs::write(cwd.join("station.toml"), "[capture]\ndir = \"caps\"\n").unwrap();
    let out = station(&cwd, &[], &["config", "check"]);
    assert!(text(&out.stderr).contains("working directory"), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("dir = \"caps\""));
    let out = station(&cwd, &[("STATION_CONFIG", "/nonexistent.toml")], &["config", "check", "station.toml"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));

    // A variable that names no file is an error, not a silent fall-through.
    let out = station(&cwd, &[("STATION_CONFIG", "/nonexistent.toml")], &["config", "check"]);
    assert_eq!(out.status.code(), Some(i32::from(exit::USAGE)), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("/nonexistent.toml"), "{}", text(&out.stderr));
}

#[test]
fn usage_and_config_errors_share_one_code_other_errors_another() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("bad.toml"), "[imu]\nsample_rate_hz = -5\n").unwrap();
    let usage = Some(i32::from(exit::USAGE));
    assert_eq!(station(d, &[], &["run", "--no-such-flag"]).status.code(), usage);
    assert_eq!(station(d, &[], &["config", "check", "bad.toml"]).status.code(), usage);
    assert_eq!(station(d, &[], &["path", "check", "--config", "bad.toml"]).status.code(), usage);
    assert_eq!(station(d, &[], &["run", "--serial", "../x"]).status.code(), usage);
    // A missing capture is an error of the world, not of the command line.
    std::fs::write(d.join("ok.toml"), "").unwrap();
    let out = station(d, &[], &["replay", "missing.bin", "--config", "ok.toml", "--out", "r.json"]);
    assert_eq!(out.status.code(), Some(i32::from(exit::ERROR)), "{}", text(&out.stderr));
}

#[test]
fn what_a_store_holds_reaches_the_terminal_escaped() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("station.toml"), "[store]\ndatabase = \"runs.db\"\n").unwrap();
    // A store written by something else (an older station, a hand edit).
    let store = Store::open(&d.join("runs.db")).unwrap();
    let id = store
        .begin(&NewRun {
            model: "RLG\u{7}".into(),
            serial_number: "SN\u{1b}[2J\u{1b}[31m".into(),
            stage: "gyro".into(),
            mode: "table".into(),
            config_toml: String::new(),
            config_digest: "d".into(),
            capture_path: None,
            operator: Some("Op\u{1b}[31m".into()),
        })
        .unwrap();
    store.finish(id, &station::store::RunStatus::Failed("bad\rline\u{1b}]0;title\u{7}".into()), None, None).unwrap();
    drop(store);
    for args in [&["results", "list"][..], &["results", "show", "1"]] {
        let out = station(d, &[], args);
        assert_eq!(out.status.code(), Some(0), "{args:?}: {}", text(&out.stderr));
        let shown = text(&out.stdout);
        assert!(!out.stdout.iter().any(|&b| b == 0x1b || b == 0x07 || b == b'\r'), "{args:?}: {shown:?}");
        assert!(shown.contains("SN\\u{1b}[2J") && shown.contains("Op\\u{1b}[31m"), "{args:?}: {shown}");
    }
}

#[test]
fn path_check_prints_every_sigma_with_significant_digits() {
    let dir = tempfile::tempdir().unwrap();
    let out = station(dir.path(), &[], &["path", "check"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let printed = text(&out.stdout);
    let sigmas: Vec<(String, f64)> = printed
        .lines()
        .skip_while(|l| !l.starts_with("predicted 1-sigma"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f[0].to_string(), f[1].parse::<f64>().unwrap())
        })
        .collect();
    assert_eq!(sigmas.len(), 15, "{printed}");
    // The accelerometer biases (about 4e-6 m/s^2) are not printed as 0.
    assert!(sigmas.iter().all(|(_, s)| *s > 0.0), "{sigmas:?}");
    // Nor in the observability table's prior sigma and sigma columns.
    let table: Vec<(f64, f64)> = printed
        .lines()
        .skip_while(|l| !l.starts_with("state "))
        .skip(1)
        .take_while(|l| !l.starts_with("steps found"))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f[2].parse::<f64>().unwrap(), f[3].parse::<f64>().unwrap())
        })
        .collect();
    assert_eq!(table.len(), 15, "{printed}");
    assert!(table.iter().all(|(prior, sigma)| *prior > 0.0 && *sigma > 0.0), "{table:?}\n{printed}");
}

/// `-v` / `-q` on any command, shell completions and man pages from the
/// same definitions as `--help`.
#[test]
fn verbosity_flags_completions_and_man_pages() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A capture that does not exist: the error is said at every verbosity,
    // and -q still prints it (errors are never hidden).
    let quiet = station(d, &[], &["-q", "decode", "missing.bin"]);
    assert_eq!(quiet.status.code(), Some(1), "{}", text(&quiet.stderr));
    assert!(text(&quiet.stderr).contains("missing.bin"), "{}", text(&quiet.stderr));
    // Logs: info by default, debug with -v, warnings only with -q (the
    // covariance check logs its alignment at debug).
    std::fs::write(d.join("station.toml"), "").unwrap();
    let check = |flags: &[&str]| {
        let mut args = flags.to_vec();
        args.extend(["path", "check"]);
        let o = station(d, &[], &args);
        assert!(o.status.success(), "{}", text(&o.stderr));
        text(&o.stderr)
    };
    let (plain, verbose) = (check(&[]), check(&["-v"]));
    assert!(!plain.contains("DEBUG"), "{plain}");
    assert!(verbose.contains("DEBUG") && verbose.contains("coarse alignment"), "{verbose}");
    // A candump log with a bad line: a warning, kept by -q, gone with -qq.
    std::fs::write(d.join("bad.log"), "(1.000000) can0 180#0102030405060708\nnot a candump line\n").unwrap();
    let decode = |flags: &[&str]| {
        let mut args = flags.to_vec();
        args.extend(["decode", "bad.log", "--can"]);
        text(&station(d, &[], &args).stderr)
    };
    let (q, qq) = (decode(&["-q"]), decode(&["-qq"]));
    assert!(q.contains("WARN") && q.contains("unparseable"), "{q}");
    assert!(!qq.contains("WARN"), "{qq}");
    let env = station(d, &[("RUST_LOG", "debug")], &["-q", "path", "check"]);
    assert!(text(&env.stderr).contains("DEBUG"), "RUST_LOG decides when set: {}", text(&env.stderr));

    let bash = station(d, &[], &["completions", "bash"]);
    assert!(bash.status.success());
    let script = text(&bash.stdout);
    assert!(script.contains("_station()") && script.contains("replay") && script.contains("--stage1"), "{script}");
    let bad = station(d, &[], &["completions", "tcsh"]);
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad.stderr));

    let man = station(d, &[], &["man"]);
    assert!(man.status.success());
    assert!(text(&man.stdout).contains(".TH station 1"), "{}", text(&man.stdout));
    let pages = d.join("man1");
    let out = station(d, &[], &["man", "--out", pages.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let replay = std::fs::read_to_string(pages.join("station-replay.1")).unwrap();
    assert!(replay.contains(".TH station-replay 1") && replay.contains("stage1"), "{replay}");
}

/// The commands `station --help` lists (or `station CMD --help`, for CMD's).
fn subcommands(dir: &Path, path: &[&str]) -> Vec<String> {
    let mut args = path.to_vec();
    args.push("--help");
    let out = text(&station(dir, &[], &args).stdout);
    out.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

/// `--config` has one meaning, the station's config found by the one
/// search, on every command and subcommand that takes it.
#[test]
fn config_means_the_station_config_on_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut with_config = Vec::new();
    let mut paths: Vec<Vec<String>> = subcommands(d, &[]).into_iter().map(|c| vec![c]).collect();
    assert!(paths.len() >= 15, "{paths:?}");
    while let Some(path) = paths.pop() {
        let args: Vec<&str> = path.iter().map(String::as_str).collect();
        let mut help = args.clone();
        help.push("--help");
        let out = station(d, &[], &help);
        assert_eq!(out.status.code(), Some(0), "{help:?}: {}", text(&out.stderr));
        let h = text(&out.stdout);
        if let Some(at) = h.find("--config <CONFIG>") {
            // Beside the flag (short help) or on the lines below it (long help).
            let mut lines = h[at + "--config <CONFIG>".len()..].lines();
            let beside = lines.next().unwrap_or("").trim();
            let said = match beside {
                "" => lines.map(str::trim).take_while(|l| !l.is_empty()).collect::<Vec<_>>().join(" "),
                b => b.to_string(),
            };
            assert_eq!(said, station::cli::locate::CONFIG_HELP, "{}: {h}", path.join(" "));
            with_config.push(path.join(" "));
        }
        for sub in subcommands(d, &args) {
            let mut p = path.clone();
            p.push(sub);
            paths.push(p);
        }
    }
    with_config.sort();
    for cmd in ["ctl status", "daemon", "noise", "path check", "replay", "report", "results list", "run", "sim"] {
        assert!(with_config.iter().any(|c| c == cmd), "{cmd} has the one --config: {with_config:?}");
    }
}

/// `station replay` finds the station's config like every command: the
/// capture's config as ./station.toml gives the same result as --config.
#[test]
fn replay_finds_the_config_like_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    for f in ["serial_short.bin", "serial_short.bin.json"] {
        std::fs::copy(data.join(f), d.join(f)).unwrap();
    }
    std::fs::copy(data.join("serial_short.toml"), d.join("station.toml")).unwrap();
    let replay = |env: &[(&str, &str)], extra: &[&str], out: &str| {
        let mut args = vec!["replay", "serial_short.bin", "--stage1", "none", "-q", "--out", out];
        args.extend_from_slice(extra);
        let o = station(d, env, &args);
        assert!(matches!(o.status.code(), Some(0) | Some(3)), "{args:?}: {}", text(&o.stderr));
        std::fs::read(d.join(out)).unwrap()
    };
    let flag = replay(&[], &["--config", "station.toml"], "flag.json");
    let found = replay(&[], &[], "found.json");
    assert!(flag == found, "./station.toml found gives what --config station.toml gives");
    std::fs::rename(d.join("station.toml"), d.join("capture.toml")).unwrap();
    let by_env = replay(&[("STATION_CONFIG", "capture.toml")], &[], "env.json");
    assert!(flag == by_env, "$STATION_CONFIG found gives the same");
}
