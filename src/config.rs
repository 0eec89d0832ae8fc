//! `station.toml`: the schema, its defaults, and validation.
//!
//! Every key has a default that suits the simulated station; unknown keys are
//! refused by serde (`deny_unknown_fields`), and values are range-checked
//! after parsing with the full key name in the error (docs/icd.md section 4).
//! Each section's type lives beside the code that uses it; this file only
//! assembles them and owns the sections that have no other home.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use station_drivers::sim::SimConfig;

pub use crate::engine::check::{Checker, ConfigIssue};
pub use crate::engine::{EngineConfig, ImuConfig, SiteConfig};
pub use crate::table::{TableConfig, TableKind};

use crate::engine::FilterConfig;
use crate::path::PathConfig;
use crate::report::config::SpecConfig;
use crate::stage1::config::Stage1Config;
use crate::web::config::WebConfig;

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub site: SiteConfig,
    pub station: StationConfig,
    pub imu: ImuConfig,
    pub interface: InterfaceConfig,
    pub table: TableConfig,
    pub capture: CaptureConfig,
    pub store: StoreConfig,
    pub control: ControlConfig,
    pub filter: FilterConfig,
    pub path: PathConfig,
    pub sim: SimConfig,
    pub stage1: Stage1Config,
    pub spec: SpecConfig,
    pub web: WebConfig,
    pub noise: crate::noise::config::NoiseConfig,
    pub verify: crate::verify::config::VerifyConfig,
}

/// No station config comes near this; anything larger is not one.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path} is larger than {limit} bytes: it is not a station.toml (is it the right file?)")]
    TooLarge { path: PathBuf, limit: u64 },
    #[error("config {path} is not valid TOML for the station: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path} has {} problem(s):\n{}", issues.len(), issues.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Invalid { path: PathBuf, issues: Vec<ConfigIssue> },
}

impl Config {
    /// Read, parse and validate a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        use std::io::Read;
        let read_err = |source| ConfigError::Read { path: path.to_path_buf(), source };
        let mut text = String::new();
        // Bounded: `/dev/zero` or a capture given by mistake is refused, not read whole.
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_string(&mut text))
            .map_err(read_err)?;
        if text.len() as u64 > MAX_CONFIG_BYTES {
            return Err(ConfigError::TooLarge { path: path.to_path_buf(), limit: MAX_CONFIG_BYTES });
        }
        Self::from_toml_str(&text, path)
    }

    /// Parse and validate; `path` is only used in messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut cfg: Config = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        // filter.model not written: the path preset's default.
        if let (Some(model), _) = crate::path::filter_model_choice(Some(text)) {
            cfg.filter.model = model;
        }
        let issues = cfg.check();
        if issues.is_empty() {
            Ok(cfg)
        } else {
            Err(ConfigError::Invalid { path: path.to_path_buf(), issues })
        }
    }

    /// All range and consistency problems, empty when the config is usable.
    pub fn check(&self) -> Vec<ConfigIssue> {
        let mut c = Checker::new();
        c.section("site", |c| self.site.check(c));
        c.section("station", |c| self.station.check(c));
        c.section("imu", |c| self.imu.check(c));
        c.section("interface", |c| self.interface.check(c));
        c.section("table", |c| self.table.check(c));
        c.section("capture", |c| self.capture.check(c));
        c.section("store", |c| self.store.check(c));
        c.section("control", |c| self.control.check(c));
        c.section("filter", |c| self.filter.check(c));
        c.section("path", |c| self.path.check(c, &self.table));
        c.section("sim", |c| self.sim.check(&mut |key, reason| c.fail(key, reason)));
        c.section("stage1", |c| self.stage1.check(c));
        c.section("spec", |c| self.spec.check(c));
        c.section("web", |c| self.web.check(c));
        c.section("noise", |c| self.noise.check(c));
        c.section("verify", |c| self.verify.check(c));
        c.issues
    }

    /// What the engine reads of this config (it checks only that).
    pub fn engine(&self) -> EngineConfig {
        EngineConfig {
            site: self.site.clone(),
            imu: self.imu.clone(),
            filter: self.filter.clone(),
            strip_dither: self.interface.strip_dither(),
        }
    }

    /// The fully defaulted config as TOML (what `station config check` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot print config: {e}\n"))
    }

    /// SHA-256 of the canonical TOML of this config, hex: the config digest
    /// recorded in capture sidecars, results and reports.
    pub fn digest(&self) -> String {
        use sha2::{Digest, Sha256};
        let canonical = serde_json::to_string(self).unwrap_or_default();
        let hash = Sha256::digest(canonical.as_bytes());
        hash.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Where the IMU samples come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InterfaceKind {
    /// The simulated IMU, served on a pty as a mock serial device.
    Sim,
    Serial,
    Can,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InterfaceConfig {
    pub kind: InterfaceKind,
    pub serial: SerialConfig,
    pub can: CanConfig,
    /// Strip the mechanical dither in the station. Default: on for serial and
    /// sim, off for CAN (the unit strips it before sending).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub strip_dither: Option<bool>,
}

impl Default for InterfaceConfig {
    fn default() -> Self {
        Self {
            kind: InterfaceKind::Sim,
            serial: SerialConfig::default(),
            can: CanConfig::default(),
            strip_dither: None,
        }
    }
}

impl InterfaceConfig {
    pub fn strip_dither(&self) -> bool {
        self.strip_dither.unwrap_or(self.kind != InterfaceKind::Can)
    }

    fn check(&self, c: &mut Checker) {
        c.section("serial", |c| {
            c.non_empty("device", &self.serial.device.to_string_lossy());
            c.range("baud", self.serial.baud as f64, 1200.0, 12_000_000.0, "baud");
        });
        c.section("can", |c| {
            c.non_empty("interface", &self.can.interface);
            if self.can.id_base > 0x7FC {
                c.fail(
                    "id_base",
                    format!("{:#x} leaves no room for base+3 in 11-bit ids (max 0x7fc)", self.can.id_base),
                );
            }
        });
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialConfig {
    pub device: PathBuf,
    pub baud: u32,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self { device: PathBuf::from("/dev/ttyUSB0"), baud: 921_600 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanConfig {
    pub interface: String,
    pub id_base: u16,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self { interface: "can0".into(), id_base: 0x180 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureConfig {
    /// Raw captures and their sidecars go here (relative to the working directory).
    pub dir: PathBuf,
    /// Flush the capture buffer at least this often.
    pub flush_interval_s: f64,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self { dir: PathBuf::from("var/captures"), flush_interval_s: 1.0 }
    }
}

impl CaptureConfig {
    fn check(&self, c: &mut Checker) {
        c.non_empty("dir", &self.dir.to_string_lossy());
        c.range("flush_interval_s", self.flush_interval_s, 0.01, 60.0, "s");
    }
}

/// Which back end holds the run history (docs/store.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StoreKind {
    /// The station's own SQLite file (`database`).
    #[default]
    Sqlite,
    /// A PostgreSQL server shared by many stations (`url`), with the local
    /// SQLite file as the queue while it is away.
    Postgres,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreConfig {
    /// `sqlite` (default) or `postgres`.
    pub kind: StoreKind,
    /// The SQLite run history (with `kind = "postgres"`: this station's
    /// copy and its queue for the server).
    pub database: PathBuf,
    /// Result files are written here.
    pub results_dir: PathBuf,
    /// The PostgreSQL server: a `postgresql://user@host/db` URL or
    /// `host=... dbname=... user=...` pairs, never with the password.
    pub url: String,
    /// A file whose first line is the server password (kept out of the config).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub password_file: Option<PathBuf>,
    /// The name of an environment variable holding the server password.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub password_env: Option<String>,
    /// Seconds before a connection attempt to the server gives up.
    pub connect_timeout_s: f64,
    /// Seconds between delivery attempts of the local queue while the server is away.
    pub retry_interval_s: f64,
}

impl Default for StoreConfig {
    fn default() -> Self {
        Self {
            kind: StoreKind::Sqlite,
            database: PathBuf::from("var/station.db"),
            results_dir: PathBuf::from("var/results"),
            url: String::new(),
            password_file: None,
            password_env: None,
            connect_timeout_s: 3.0,
            retry_interval_s: 5.0,
        }
    }
}

impl StoreConfig {
    fn check(&self, c: &mut Checker) {
        c.non_empty("database", &self.database.to_string_lossy());
        c.non_empty("results_dir", &self.results_dir.to_string_lossy());
        c.range("connect_timeout_s", self.connect_timeout_s, 0.1, 60.0, "s");
        c.range("retry_interval_s", self.retry_interval_s, 0.1, 3600.0, "s");
        if self.kind == StoreKind::Postgres {
            if self.url.trim().is_empty() {
                c.fail("url", "kind = \"postgres\" needs the server, e.g. \"host=db.lab dbname=station user=station\"");
            } else if let Err(e) = self.url.parse::<tokio_postgres::Config>() {
                c.fail("url", format!("not a PostgreSQL connection string: {e}"));
            } else if self.url.parse::<tokio_postgres::Config>().is_ok_and(|u| u.get_password().is_some()) {
                c.fail(
                    "url",
                    "holds a password, which would be in the config snapshot: use password_file or password_env",
                );
            }
        }
        if self.password_file.is_some() && self.password_env.is_some() {
            c.fail("password_file", "give password_file or password_env, not both");
        }
        if let Some(v) = &self.password_env {
            if v.is_empty() || v.contains('=') || v.contains('\0') {
                c.fail("password_env", "must be the name of an environment variable");
            }
        }
    }

    /// The server password, from `password_file` (its first line) or the
    /// variable `password_env` names; none when neither is set.
    pub fn password(&self) -> Result<Option<String>, String> {
        if let Some(f) = &self.password_file {
            let text = std::fs::read_to_string(f)
                .map_err(|e| format!("store.password_file {}: {e}; check the file and its permissions", f.display()))?;
            return Ok(Some(text.lines().next().unwrap_or("").to_string()));
        }
        if let Some(v) = &self.password_env {
            return match std::env::var(v) {
                Ok(p) => Ok(Some(p)),
                Err(_) => Err(format!("store.password_env names ${v}, which is not set; set it or fix the key")),
            };
        }
        Ok(None)
    }
}

/// This station among many (runs on a shared store carry its name).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationConfig {
    /// Unique within a fleet; default: the host name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

impl StationConfig {
    fn check(&self, c: &mut Checker) {
        if let Some(n) = &self.name {
            let ok = !n.is_empty()
                && n.len() <= 64
                && n.chars().all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '.' | '_' | '-'));
            if !ok {
                c.fail("name", "1 to 64 of A-Z a-z 0-9 . _ -");
            }
        }
    }

    /// `name`, else the host name.
    pub fn resolved_name(&self) -> String {
        self.name.clone().unwrap_or_else(host_name)
    }
}

/// The machine's host name (`station` when it has none).
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let name: String = String::from_utf8_lossy(&buf[..end])
        .chars()
        .map(|ch| if ch.is_ascii_alphanumeric() || matches!(ch, '.' | '_' | '-') { ch } else { '_' })
        .take(64)
        .collect();
    if ok && !name.is_empty() {
        name
    } else {
        "station".into()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// The control socket (newline-delimited JSON), created mode 0660.
    pub socket: PathBuf,
    /// A run whose IMU stays disconnected (or silent) this long fails.
    pub imu_lost_timeout_s: f64,
    /// IMU seconds to wait for the unit to come to rest before a dwell fails.
    pub stillness_timeout_s: f64,
    /// Confirm operator prompts without waiting for a person. Default: on
    /// when the simulator plays the operator (a dry run), off otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub auto_confirm: Option<bool>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            socket: PathBuf::from("var/station.sock"),
            imu_lost_timeout_s: 30.0,
            stillness_timeout_s: 120.0,
            auto_confirm: None,
        }
    }
}

impl ControlConfig {
    fn check(&self, c: &mut Checker) {
        c.non_empty("socket", &self.socket.to_string_lossy());
        // sun_path is 108 bytes including the NUL.
        if self.socket.as_os_str().len() > 107 {
            c.fail("socket", "path is longer than a Unix socket allows (107 bytes)");
        }
        c.range("imu_lost_timeout_s", self.imu_lost_timeout_s, 1.0, 3600.0, "s");
        c.range("stillness_timeout_s", self.stillness_timeout_s, 5.0, 3600.0, "s");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_default() {
        let cfg = Config::from_toml_str("", Path::new("t.toml")).unwrap();
        assert_eq!(cfg, Config::default());
    }

    #[test]
    fn unknown_key_is_refused_by_name() {
        let err = Config::from_toml_str("[imu]\nsample_rate = 2000\n", Path::new("t.toml")).unwrap_err();
        assert!(err.to_string().contains("sample_rate"), "{err}");
    }

    #[test]
    fn out_of_range_names_the_key() {
        let err = Config::from_toml_str("[imu]\nsample_rate_hz = 50\n", Path::new("t.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("imu.sample_rate_hz") && msg.contains("100"), "{msg}");
    }

    #[test]
    fn printed_config_parses_back_identically() {
        let cfg = Config::default();
        let back = Config::from_toml_str(&cfg.to_toml(), Path::new("t.toml")).unwrap();
        assert_eq!(back, cfg);
    }
}
