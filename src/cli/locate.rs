//! Finding the station's config, and the paths in it.
//!
//! `--config FILE`, else `$STATION_CONFIG`, else `./station.toml`, else
//! `/etc/station/station.toml`, else the built-in defaults (the simulated
//! station). Relative paths in a config file resolve against the file's
//! directory; under systemd, data paths (captures, store, results) against
//! `$STATE_DIRECTORY` and the control socket against `$RUNTIME_DIRECTORY`.
//! So `station ctl status` on the machine of an installed daemon needs no
//! flags, and `cargo run -- run` in a checkout keeps its data under `./var`.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::Config;

pub const ENV_CONFIG: &str = "STATION_CONFIG";

/// `--config` of every command: one meaning, the station's config, found
/// by [`locate`]. A file with another role has a flag of its own.
pub const CONFIG_HELP: &str = "The station's config: this file, else $STATION_CONFIG, else ./station.toml, \
     else /etc/station/station.toml, else the built-in defaults (the simulated station)";
pub const SYSTEM_CONFIG: &str = "/etc/station/station.toml";

/// Where the config came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Found {
    Flag(PathBuf),
    Env(PathBuf),
    Local(PathBuf),
    System(PathBuf),
    Defaults,
}

impl Found {
    pub fn path(&self) -> Option<&Path> {
        match self {
            Found::Flag(p) | Found::Env(p) | Found::Local(p) | Found::System(p) => Some(p),
            Found::Defaults => None,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Found::Flag(p) => format!("{} (--config)", p.display()),
            Found::Env(p) => format!("{} (${ENV_CONFIG})", p.display()),
            Found::Local(p) => format!("{} (in the working directory)", p.display()),
            Found::System(p) => format!("{} (the installed station)", p.display()),
            Found::Defaults => "the built-in defaults (the simulated station)".into(),
        }
    }
}

/// The search, with the environment and file system passed in (testable).
pub fn locate_in(flag: Option<&Path>, env: Option<&str>, exists: impl Fn(&Path) -> bool) -> Found {
    if let Some(p) = flag {
        return Found::Flag(p.to_path_buf());
    }
    // Set but empty counts as unset, as for most Unix variables.
    if let Some(e) = env.filter(|e| !e.is_empty()) {
        return Found::Env(PathBuf::from(e));
    }
    let local = PathBuf::from("station.toml");
    if exists(&local) {
        return Found::Local(local);
    }
    let system = PathBuf::from(SYSTEM_CONFIG);
    if exists(&system) {
        return Found::System(system);
    }
    Found::Defaults
}

pub fn locate(flag: Option<&Path>) -> Found {
    let env = std::env::var(ENV_CONFIG).ok();
    locate_in(flag, env.as_deref(), |p| p.exists())
}

/// The config the search finds, loaded, with its relative paths resolved.
pub fn load_config(flag: Option<&Path>) -> anyhow::Result<Config> {
    Ok(load_located(flag)?.0)
}

/// [`load_config`], and where the config came from.
pub fn load_located(flag: Option<&Path>) -> anyhow::Result<(Config, Found)> {
    let found = locate(flag);
    let mut cfg = match found.path() {
        Some(p) => Config::load(p).with_context(|| format!("the config found: {}", found.describe()))?,
        None => {
            tracing::info!("no config found (--config, ${ENV_CONFIG}, ./station.toml, {SYSTEM_CONFIG}): using the built-in defaults (the simulated station)");
            Config::default()
        }
    };
    let base = found.path().map(config_dir).unwrap_or_default();
    let state = systemd_dir("STATE_DIRECTORY");
    let runtime = systemd_dir("RUNTIME_DIRECTORY");
    resolve_paths(&mut cfg, &base, state.as_deref(), runtime.as_deref());
    Ok((cfg, found))
}

/// The directory of a config file ("" for a bare file name: the working directory).
fn config_dir(p: &Path) -> PathBuf {
    p.parent().map(Path::to_path_buf).unwrap_or_default()
}

/// systemd's `$STATE_DIRECTORY` etc. (the first, when the unit lists several).
fn systemd_dir(var: &str) -> Option<PathBuf> {
    std::env::var_os(var)
        .and_then(|v| v.to_str().and_then(|s| s.split(':').next()).map(PathBuf::from))
        .filter(|p| p.is_absolute())
}

/// Relative data paths against `state` (else `base`), the socket against
/// `runtime` (else `base`). Absolute paths are left alone.
pub fn resolve_paths(cfg: &mut Config, base: &Path, state: Option<&Path>, runtime: Option<&Path>) {
    let data_base = state.unwrap_or(base);
    let rebase = |p: &mut PathBuf, b: &Path| {
        if p.is_relative() && !b.as_os_str().is_empty() {
            *p = b.join(&*p);
        }
    };
    rebase(&mut cfg.capture.dir, data_base);
    rebase(&mut cfg.store.database, data_base);
    rebase(&mut cfg.store.results_dir, data_base);
    rebase(&mut cfg.control.socket, runtime.unwrap_or(base));
    // A secret beside the config file, not in the state directory.
    if let Some(p) = &mut cfg.store.password_file {
        rebase(p, base);
    }
    // A secret beside its config (empty: no token file).
    if cfg.web.has_token() {
        rebase(&mut cfg.web.token_file, base);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_search_order_is_flag_env_local_system_defaults() {
        let none = |_: &Path| false;
        let all = |_: &Path| true;
        let only_system = |p: &Path| p == Path::new(SYSTEM_CONFIG);
        assert_eq!(locate_in(Some(Path::new("a.toml")), Some("b.toml"), all), Found::Flag("a.toml".into()));
        assert_eq!(locate_in(None, Some("b.toml"), all), Found::Env("b.toml".into()));
        assert_eq!(locate_in(None, Some(""), all), Found::Local("station.toml".into()));
        assert_eq!(locate_in(None, None, only_system), Found::System(SYSTEM_CONFIG.into()));
        assert_eq!(locate_in(None, None, none), Found::Defaults);
    }

    #[test]
    fn relative_paths_follow_the_config_file_or_systemd() {
        let mut cfg = Config::default();
        cfg.store.database = "/abs/station.db".into();
        resolve_paths(&mut cfg, Path::new("/etc/lab"), None, None);
        assert_eq!(cfg.capture.dir, Path::new("/etc/lab/var/captures"));
        assert_eq!(cfg.store.database, Path::new("/abs/station.db"));
        assert_eq!(cfg.control.socket, Path::new("/etc/lab/var/station.sock"));

        let mut cfg = Config::default();
        resolve_paths(
            &mut cfg,
            Path::new("/etc/station"),
            Some(Path::new("/var/lib/station")),
            Some(Path::new("/run/station")),
        );
        assert_eq!(cfg.store.results_dir, Path::new("/var/lib/station/var/results"));
        assert_eq!(cfg.control.socket, Path::new("/run/station/var/station.sock"));

        // A config in the working directory keeps its paths as written.
        let mut cfg = Config::default();
        resolve_paths(&mut cfg, Path::new(""), None, None);
        assert_eq!(cfg.capture.dir, Path::new("var/captures"));
    }
}
