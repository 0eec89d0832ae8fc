//! `[web]`: the page beside the table (docs/web.md).

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::engine::check::Checker;

/// The shortest token accepted: a guessable token is no lock.
pub const MIN_TOKEN_CHARS: usize = 16;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WebConfig {
    /// `ADDRESS:PORT` the page is served on, e.g. "127.0.0.1:8787"; empty:
    /// no page. An address beyond loopback needs `token_file`.
    pub listen: String,
    /// A file holding the access token (one line, at least 16 characters);
    /// empty: no token (allowed on loopback only). Relative to the config
    /// file's directory.
    pub token_file: PathBuf,
    /// With a token: the live view, the run list, certificates and exports
    /// may be read without it (state-changing requests still need it).
    pub read_only_without_token: bool,
}

impl WebConfig {
    /// The address to serve on, when the page is on.
    pub fn listen_addr(&self) -> Option<SocketAddr> {
        self.listen.trim().parse().ok()
    }

    pub fn has_token(&self) -> bool {
        !self.token_file.as_os_str().is_empty()
    }

    pub fn check(&self, c: &mut Checker) {
        if self.read_only_without_token && !self.has_token() {
            c.fail("read_only_without_token", "needs web.token_file: without a token everything is open already");
        }
        if self.listen.trim().is_empty() {
            return;
        }
        match self.listen.trim().parse::<SocketAddr>() {
            Err(_) => c.fail(
                "listen",
                format!(
                    "'{}' is not an ADDRESS:PORT (e.g. \"127.0.0.1:8787\", \"[::1]:8787\", \"0.0.0.0:8787\")",
                    self.listen
                ),
            ),
            Ok(addr) if !addr.ip().is_loopback() && !self.has_token() => c.fail(
                "token_file",
                format!(
                    "web.listen = \"{addr}\" is beyond loopback: a token is required; put one (at least \
                     {MIN_TOKEN_CHARS} characters) in a file readable by the station only and set web.token_file"
                ),
            ),
            Ok(_) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn issues(w: &WebConfig) -> Vec<String> {
        let mut c = Checker::new();
        c.section("web", |c| w.check(c));
        c.issues.iter().map(|i| i.to_string()).collect()
    }

    #[test]
    fn off_by_default_and_loopback_needs_no_token() {
        assert!(issues(&WebConfig::default()).is_empty());
        assert_eq!(WebConfig::default().listen_addr(), None);
        let w = WebConfig { listen: "127.0.0.1:8787".into(), ..Default::default() };
        assert!(issues(&w).is_empty());
        assert_eq!(w.listen_addr().unwrap().port(), 8787);
        assert!(issues(&WebConfig { listen: "[::1]:8787".into(), ..Default::default() }).is_empty());
    }

    #[test]
    fn beyond_loopback_a_token_file_is_required() {
        let w = WebConfig { listen: "0.0.0.0:8787".into(), ..Default::default() };
        let i = issues(&w);
        assert_eq!(i.len(), 1, "{i:?}");
        assert!(i[0].starts_with("web.token_file") && i[0].contains("beyond loopback"), "{i:?}");
        let w = WebConfig { token_file: "token".into(), ..w };
        assert!(issues(&w).is_empty());
    }

    #[test]
    fn bad_values_name_the_key() {
        let i = issues(&WebConfig { listen: "localhost".into(), ..Default::default() });
        assert!(i[0].starts_with("web.listen") && i[0].contains("ADDRESS:PORT"), "{i:?}");
        let i = issues(&WebConfig { read_only_without_token: true, ..Default::default() });
        assert!(i[0].starts_with("web.read_only_without_token"), "{i:?}");
    }
}
