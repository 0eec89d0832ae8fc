//! Who may do what on the page: the token, the read-only switch, and the
//! same-origin rules that keep another site (or a DNS name rebound to this
//! machine) from driving the station through a visitor's browser.
//!
//! Pure functions of the request's method and headers, tested here; the
//! server applies [`Access::decide`] to every request before its handler.

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};

use super::config::{WebConfig, MIN_TOKEN_CHARS};

/// The cookie the page's login sets (HttpOnly, SameSite=Strict).
pub const COOKIE: &str = "station_token";

#[derive(Debug, Clone)]
pub struct Access {
    token: Option<String>,
    read_only_without_token: bool,
    /// Served on loopback: the Host must name loopback too (DNS rebinding).
    loopback: bool,
}

/// Why a request is refused: the status code and what the client is told.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    pub status: u16,
    pub message: String,
}

impl Refusal {
    fn new(status: u16, message: impl Into<String>) -> Self {
        Self { status, message: message.into() }
    }
}

/// What the server needs to know of a request.
#[derive(Debug, Clone, Copy, Default)]
pub struct RequestHead<'a> {
    /// GET and HEAD read; everything else changes state.
    pub method: &'a str,
    pub host: Option<&'a str>,
    pub origin: Option<&'a str>,
    /// `Sec-Fetch-Site`, sent by browsers.
    pub fetch_site: Option<&'a str>,
    pub authorization: Option<&'a str>,
    pub cookie: Option<&'a str>,
    pub content_type: Option<&'a str>,
}

impl Access {
    /// From `[web]`, reading the token file.
    pub fn from_config(cfg: &WebConfig, listen: SocketAddr) -> Result<Self, TokenError> {
        let token = if cfg.has_token() { Some(read_token(&cfg.token_file)?) } else { None };
        Ok(Self::new(token, cfg.read_only_without_token, listen.ip().is_loopback()))
    }

    pub fn new(token: Option<String>, read_only_without_token: bool, loopback: bool) -> Self {
        Self { token, read_only_without_token, loopback }
    }

    pub fn needs_token(&self) -> bool {
        self.token.is_some()
    }

    /// Is `candidate` the token (compared in constant time)?
    pub fn token_matches(&self, candidate: &str) -> bool {
        self.token.as_deref().is_some_and(|t| constant_time_eq(t.as_bytes(), candidate.as_bytes()))
    }

    /// `Ok` when the request may go on to its handler. `public`: the page's
    /// own files and its login, which need no token (they hold no data).
    pub fn decide(&self, req: &RequestHead, public: bool) -> Result<(), Refusal> {
        let Some(host) = req.host.map(str::trim).filter(|h| !h.is_empty()) else {
            return Err(Refusal::new(400, "a Host header is required"));
        };
        if self.loopback && !is_loopback_host(host) {
            return Err(Refusal::new(
                403,
                format!("this page is served on loopback only; '{host}' is not a loopback name (open http://127.0.0.1:PORT/)"),
            ));
        }
        let changes_state = !matches!(req.method, "GET" | "HEAD");
        if changes_state {
            same_origin(host, req.origin, req.fetch_site)?;
            // A cross-site HTML form cannot send JSON: one more wall against forged requests.
            let json = req.content_type.is_some_and(|c| c.trim().to_ascii_lowercase().starts_with("application/json"));
            if !json {
                return Err(Refusal::new(415, "a state-changing request sends Content-Type: application/json"));
            }
        }
        if public {
            return Ok(());
        }
        if let Some(token) = &self.token {
            let presented = presented_token(req);
            let ok = presented.is_some_and(|p| constant_time_eq(p.as_bytes(), token.as_bytes()));
            let open_read = !changes_state && self.read_only_without_token;
            if !ok && !open_read {
                return Err(Refusal::new(
                    401,
                    if presented.is_some() {
                        "wrong token: log in again with the token in web.token_file"
                    } else {
                        "this station needs its token (web.token_file): log in on the page, or send \
                         Authorization: Bearer TOKEN"
                    },
                ));
            }
        }
        Ok(())
    }
}

/// A state-changing request from a browser must come from this page: its
/// `Origin` names the same host as its `Host`, and `Sec-Fetch-Site` (when
/// sent) says same-origin. A client that sends neither is not a browser
/// acting for another site (curl, a script); the token still applies.
fn same_origin(host: &str, origin: Option<&str>, fetch_site: Option<&str>) -> Result<(), Refusal> {
    if let Some(site) = fetch_site {
        if !matches!(site.trim(), "same-origin" | "none") {
            return Err(Refusal::new(403, format!("cross-origin request refused (Sec-Fetch-Site: {site})")));
        }
    }
    if let Some(origin) = origin {
        let origin = origin.trim();
        let authority = origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://"));
        if !authority.is_some_and(|a| a.eq_ignore_ascii_case(host)) {
            return Err(Refusal::new(
                403,
                format!("cross-origin request refused: Origin {origin} is not this page ({host})"),
            ));
        }
    }
    Ok(())
}

/// `localhost`, `*.localhost`, 127.0.0.0/8 or `[::1]`, with or without a port.
pub fn is_loopback_host(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        match rest.split_once(']') {
            Some((ip, _)) => ip,
            None => return false,
        }
    } else {
        host.rsplit_once(':').map_or(host, |(n, _)| n)
    };
    let name = name.to_ascii_lowercase();
    name == "localhost" || name.ends_with(".localhost") || name.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The token from `Authorization: Bearer` or the login cookie.
fn presented_token<'a>(req: &RequestHead<'a>) -> Option<&'a str> {
    if let Some(t) = req.authorization.and_then(|a| a.trim().strip_prefix("Bearer ")) {
        return Some(t.trim());
    }
    req.cookie?.split(';').find_map(|c| c.trim().strip_prefix(COOKIE)?.strip_prefix('=')).map(str::trim)
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The token file unreadable or its token unfit (`web.token_file`).
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("web.token_file {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error(
        "web.token_file {}: the token is shorter than {min} characters; e.g. \
         `head -c 24 /dev/urandom | base64 > {}`",
        path.display(),
        path.display(),
        min = MIN_TOKEN_CHARS
    )]
    TooShort { path: PathBuf },
    #[error("web.token_file {}: the token must be one line of printable ASCII without ; , \" or \\", path.display())]
    NotPrintable { path: PathBuf },
}

/// The token file: one line of at least [`MIN_TOKEN_CHARS`] printable
/// characters (no spaces, `;` or `,`: it travels in a cookie).
pub fn read_token(path: &Path) -> Result<String, TokenError> {
    use std::io::Read;
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(4096).read_to_string(&mut text))
        .map_err(|source| TokenError::Read { path: path.to_path_buf(), source })?;
    let token = text.trim();
    if token.chars().count() < MIN_TOKEN_CHARS {
        return Err(TokenError::TooShort { path: path.to_path_buf() });
    }
    if token.chars().any(|c| !c.is_ascii_graphic() || c == ';' || c == ',' || c == '"' || c == '\\') {
        return Err(TokenError::NotPrintable { path: path.to_path_buf() });
    }
    Ok(token.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "0123456789abcdefXYZ";

    fn head<'a>(method: &'a str, host: &'a str) -> RequestHead<'a> {
        let content_type = (method == "POST").then_some("application/json");
        RequestHead { method, host: Some(host), content_type, ..Default::default() }
    }

    #[test]
    fn loopback_hosts_are_told_from_others() {
        for h in ["127.0.0.1:8787", "localhost:8787", "LOCALHOST", "[::1]:8787", "127.3.4.5", "station.localhost:1"] {
            assert!(is_loopback_host(h), "{h}");
        }
        for h in ["evil.example:8787", "10.0.0.5:8787", "[fe80::1]:8787", "127.0.0.1.evil.example", "[::1"] {
            assert!(!is_loopback_host(h), "{h}");
        }
    }

    #[test]
    fn on_loopback_a_rebound_name_is_refused() {
        let a = Access::new(None, false, true);
        assert!(a.decide(&head("GET", "127.0.0.1:8787"), false).is_ok());
        let r = a.decide(&head("GET", "attacker.example:8787"), false).unwrap_err();
        assert_eq!(r.status, 403);
        assert_eq!(a.decide(&RequestHead { method: "GET", ..Default::default() }, false).unwrap_err().status, 400);
    }

    #[test]
    fn state_changes_from_another_origin_are_refused() {
        let a = Access::new(None, false, true);
        let host = "127.0.0.1:8787";
        let mut req = head("POST", host);
        req.origin = Some("http://127.0.0.1:8787");
        req.fetch_site = Some("same-origin");
        assert!(a.decide(&req, false).is_ok());
        req.origin = Some("http://evil.example");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 403);
        req.origin = Some("http://127.0.0.1:9999");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 403, "another port is another origin");
        req.origin = Some("null");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 403);
        let mut req = head("POST", host);
        req.fetch_site = Some("cross-site");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 403);
        // Reads may be embedded or linked from anywhere; they change nothing.
        let mut req = head("GET", host);
        req.origin = Some("http://evil.example");
        assert!(a.decide(&req, false).is_ok());
        // A form post (no JSON) is refused even from the page's own origin.
        let mut req = head("POST", host);
        req.content_type = Some("application/x-www-form-urlencoded");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 415);
    }

    #[test]
    fn with_a_token_every_state_change_carries_it() {
        let a = Access::new(Some(TOKEN.into()), false, false);
        let host = "192.0.2.7:8787";
        assert_eq!(a.decide(&head("POST", host), false).unwrap_err().status, 401);
        assert_eq!(a.decide(&head("GET", host), false).unwrap_err().status, 401);
        let bearer = format!("Bearer {TOKEN}");
        let mut req = head("POST", host);
        req.authorization = Some(&bearer);
        assert!(a.decide(&req, false).is_ok());
        req.authorization = Some("Bearer 0123456789abcdefXYy");
        let r = a.decide(&req, false).unwrap_err();
        assert_eq!(r.status, 401);
        assert!(r.message.contains("wrong token"));
        let cookie = format!("theme=dark; {COOKIE}={TOKEN}");
        let mut req = head("POST", host);
        req.cookie = Some(&cookie);
        assert!(a.decide(&req, false).is_ok());
        // The token does not make a cross-origin request acceptable.
        req.origin = Some("http://evil.example");
        assert_eq!(a.decide(&req, false).unwrap_err().status, 403);
    }

    #[test]
    fn read_only_views_open_only_when_configured() {
        let a = Access::new(Some(TOKEN.into()), true, false);
        let host = "192.0.2.7:8787";
        assert!(a.decide(&head("GET", host), false).is_ok());
        assert_eq!(a.decide(&head("POST", host), false).unwrap_err().status, 401);
    }

    #[test]
    fn token_files_are_checked() {
        let dir = std::env::temp_dir().join(format!("station-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("token");
        std::fs::write(&p, format!("{TOKEN}\n")).unwrap();
        assert_eq!(read_token(&p).unwrap(), TOKEN);
        std::fs::write(&p, "short\n").unwrap();
        assert!(read_token(&p).unwrap_err().to_string().contains("shorter than 16"));
        std::fs::write(&p, "0123456789abcdef; x=1").unwrap();
        assert!(read_token(&p).unwrap_err().to_string().contains("printable"));
        assert!(read_token(&dir.join("missing")).unwrap_err().to_string().contains("web.token_file"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
