//! The page server's rules, over real loopback HTTP against the real
//! server (`station::web::start`) on a hub and a store: the token for
//! state-changing requests (and reads, unless the config opens them),
//! cross-origin and rebound-host requests refused, bad input answered with
//! a clear error, and one confirm per prompt whether it comes from the page
//! or from the control socket (`station ctl confirm`).

mod web_support;

use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use station::config::Config;
use station::control::hub::ControlCommand;
use station::control::{Hub, Prompt, State, Status};
use station::store::Store;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio_util::sync::CancellationToken;

use web_support::{request, Reply};

const TOKEN: &str = "k3y-0f-the-test-station-42";

struct Served {
    addr: SocketAddr,
    hub: Arc<Hub>,
    /// Every start/abort the page passed on to the job runner.
    commands: Arc<Mutex<Vec<String>>>,
    cancel: CancellationToken,
    _dir: tempfile::TempDir,
}

impl Served {
    fn host(&self) -> String {
        self.addr.to_string()
    }

    fn origin(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A request as the page itself sends it (same origin, JSON), with or without the token.
    async fn page(&self, method: &str, path: &str, token: Option<&str>, body: &str) -> Reply {
        let (host, origin) = (self.host(), self.origin());
        let bearer = token.map(|t| format!("Bearer {t}"));
        let mut h: Vec<(&str, &str)> = vec![("Host", &host)];
        if method != "GET" {
            h.extend([
                ("Origin", origin.as_str()),
                ("Sec-Fetch-Site", "same-origin"),
                ("Content-Type", "application/json"),
            ]);
        }
        if let Some(b) = &bearer {
            h.push(("Authorization", b));
        }
        request(self.addr, method, path, &h, body).await
    }
}

/// The page server on 127.0.0.1 (an ephemeral port) with `web` as its `[web]`.
async fn serve(token: bool, read_only_without_token: bool) -> Served {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.web.listen = "127.0.0.1:0".into();
    if token {
        let p = dir.path().join("web.token");
        std::fs::write(&p, format!("{TOKEN}\n")).unwrap();
        cfg.web.token_file = p;
    }
    cfg.web.read_only_without_token = read_only_without_token;
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    let (hub, mut rx) = Hub::new();
    let commands = Arc::new(Mutex::new(Vec::new()));
    let seen = commands.clone();
    tokio::spawn(async move {
        while let Some(c) = rx.recv().await {
            match c {
                ControlCommand::Start(req, reply) => {
                    seen.lock().unwrap().push(format!("start {:?}", req.unit.and_then(|u| u.serial_number)));
                    let _ = reply.send(Ok(Status { state: State::Starting, ..Default::default() }));
                }
                ControlCommand::Abort(reason, reply) => {
                    seen.lock().unwrap().push(format!("abort {reason:?}"));
                    let _ = reply.send(Err("no run to abort".into()));
                }
            }
        }
    });
    let store: Arc<Mutex<Box<dyn station::store::RunStore>>> =
        Arc::new(Mutex::new(Box::new(Store::open(&dir.path().join("station.db")).unwrap())));
    let cancel = CancellationToken::new();
    let web =
        station::web::start(&cfg, hub.clone(), store, cancel.clone()).await.unwrap().expect("[web] listen is set");
    Served { addr: web.addr, hub, commands, cancel, _dir: dir }
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

#[test]
fn without_the_token_state_changing_requests_are_refused() {
    rt().block_on(async {
        let s = serve(true, false).await;
        for (path, body) in [("/api/confirm", "{}"), ("/api/start", r#"{"serial_number":"SN7"}"#), ("/api/abort", "{}")]
        {
            let r = s.page("POST", path, None, body).await;
            assert_eq!(r.status, 401, "{path}: {}", r.body);
            assert!(r.error().contains("token"), "{path}: {}", r.error());
            let r = s.page("POST", path, Some("not-the-token-at-all"), body).await;
            assert_eq!(r.status, 401, "{path}: {}", r.body);
            assert!(r.error().contains("wrong token"), "{}", r.error());
        }
        assert!(
            s.commands.lock().unwrap().is_empty(),
            "nothing reached the job runner: {:?}",
            s.commands.lock().unwrap()
        );
        // Reads need it too unless the config opens them; the page itself does not (it holds no data).
        assert_eq!(s.page("GET", "/api/status", None, "").await.status, 401);
        assert_eq!(s.page("GET", "/api/runs", None, "").await.status, 401);
        assert_eq!(s.page("GET", "/api/events", None, "").await.status, 401);
        let page = s.page("GET", "/", None, "").await;
        assert_eq!(page.status, 200);
        assert!(page.body.contains("<script src=\"/app.js\""), "the page and its assets are compiled in");
        assert!(page.header("content-security-policy").is_some_and(|c| c.contains("script-src 'self'")));

        // With the token the same requests reach the hub: confirm is told there is nothing to confirm.
        let r = s.page("POST", "/api/confirm", Some(TOKEN), "{}").await;
        assert_eq!(r.status, 409, "{}", r.body);
        assert!(r.error().contains("nothing to confirm"), "{}", r.error());
        let r = s.page("POST", "/api/start", Some(TOKEN), r#"{"serial_number":"SN7","stage":"gyro"}"#).await;
        assert_eq!(r.status, 200, "{}", r.body);
        assert_eq!(s.commands.lock().unwrap().as_slice(), ["start Some(\"SN7\")"]);

        // The page's login: a wrong token gets no cookie, the right one an HttpOnly, SameSite=Strict one.
        let r = s.page("POST", "/api/login", None, r#"{"token":"guess-guess-guess-guess"}"#).await;
        assert_eq!(r.status, 401);
        assert!(r.header("set-cookie").is_none());
        let r = s.page("POST", "/api/login", None, &format!(r#"{{"token":"{TOKEN}"}}"#)).await;
        assert_eq!(r.status, 200, "{}", r.body);
        let cookie = r.header("set-cookie").expect("a cookie").to_string();
        assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
        let pair = cookie.split(';').next().unwrap().to_string();
        let host = s.host();
        let r = request(s.addr, "GET", "/api/status", &[("Host", &host), ("Cookie", &pair)], "").await;
        assert_eq!(r.status, 200, "{}", r.body);
        assert_eq!(r.json()["state"], "idle");
        s.cancel.cancel();
    });
}

#[test]
fn read_only_views_open_without_the_token_only_when_configured() {
    rt().block_on(async {
        let s = serve(true, true).await;
        assert_eq!(s.page("GET", "/api/status", None, "").await.status, 200);
        let r = s.page("GET", "/api/runs", None, "").await;
        assert_eq!(r.status, 200, "{}", r.body);
        assert_eq!(r.json(), serde_json::json!([]));
        // Still nothing changes without it.
        assert_eq!(s.page("POST", "/api/confirm", None, "{}").await.status, 401);
        assert_eq!(s.page("POST", "/api/start", None, "{}").await.status, 401);
        assert!(s.commands.lock().unwrap().is_empty());
        s.cancel.cancel();
    });
}

#[test]
fn cross_origin_and_rebound_host_requests_are_refused() {
    rt().block_on(async {
        let s = serve(true, false).await;
        let host = s.host();
        let bearer = format!("Bearer {TOKEN}");
        let json = ("Content-Type", "application/json");
        let auth = ("Authorization", bearer.as_str());
        // Another site's page, even with the token (a cookie would travel too).
        for origin in ["http://evil.example", "null", "http://127.0.0.1:1"] {
            let r =
                request(s.addr, "POST", "/api/confirm", &[("Host", &host), ("Origin", origin), json, auth], "{}").await;
            assert_eq!(r.status, 403, "{origin}: {}", r.body);
            assert!(r.error().contains("cross-origin"), "{}", r.error());
        }
        let r = request(
            s.addr,
            "POST",
            "/api/start",
            &[("Host", &host), ("Sec-Fetch-Site", "cross-site"), json, auth],
            "{}",
        )
        .await;
        assert_eq!(r.status, 403, "{}", r.body);
        // A plain HTML form (the classic forged request) cannot send JSON.
        let form = ("Content-Type", "application/x-www-form-urlencoded");
        let r = request(s.addr, "POST", "/api/start", &[("Host", &host), form, auth], "serial_number=SN1").await;
        assert_eq!(r.status, 415, "{}", r.body);
        // A DNS name rebound to 127.0.0.1: same-origin for the browser, refused by the Host rule.
        let evil = format!("evil.example:{}", s.addr.port());
        let r = request(s.addr, "GET", "/api/status", &[("Host", &evil), auth], "").await;
        assert_eq!(r.status, 403, "{}", r.body);
        let r = request(
            s.addr,
            "POST",
            "/api/start",
            &[("Host", &evil), ("Origin", &format!("http://{evil}")), json, auth],
            "{}",
        )
        .await;
        assert_eq!(r.status, 403, "{}", r.body);
        assert!(s.commands.lock().unwrap().is_empty(), "{:?}", s.commands.lock().unwrap());
        // The page's own origin passes.
        assert_eq!(s.page("POST", "/api/start", Some(TOKEN), "{}").await.status, 200);
        s.cancel.cancel();
    });
}

#[test]
fn beyond_loopback_a_token_file_is_required() {
    let err = Config::from_toml_str("[web]\nlisten = \"0.0.0.0:8787\"\n", Path::new("t.toml")).unwrap_err().to_string();
    assert!(err.contains("web.token_file") && err.contains("beyond loopback"), "{err}");
    assert!(
        Config::from_toml_str("[web]\nlisten = \"0.0.0.0:8787\"\ntoken_file = \"t\"\n", Path::new("t.toml")).is_ok()
    );
    // `station config check` says so and exits 2 (a bad config).
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("station.toml");
    std::fs::write(&p, "[web]\nlisten = \"0.0.0.0:8787\"\n").unwrap();
    let out =
        std::process::Command::new(env!("CARGO_BIN_EXE_station")).args(["config", "check"]).arg(&p).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("web.token_file"));
    // And a config with the page shows its keys.
    std::fs::write(&p, "[web]\nlisten = \"127.0.0.1:8787\"\n").unwrap();
    let out =
        std::process::Command::new(env!("CARGO_BIN_EXE_station")).args(["config", "check"]).arg(&p).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for key in ["[web]", "listen = \"127.0.0.1:8787\"", "token_file = \"\"", "read_only_without_token = false"] {
        assert!(text.contains(key), "{key} missing from:\n{text}");
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    rt().block_on(async {
        let s = serve(false, false).await;
        let cases: [(&str, &str, &str, u16, &str); 11] = [
            ("POST", "/api/start", r#"{"serial_number":"../../etc/passwd"}"#, 400, "serial number"),
            ("POST", "/api/start", r#"{"serial_number":"SN1; rm -rf /"}"#, 400, "serial number"),
            ("POST", "/api/start", r#"{"stage":"both"}"#, 400, "bad request body"),
            ("POST", "/api/start", r#"{"serial":"SN1"}"#, 400, "unknown field"),
            ("POST", "/api/start", "not json", 400, "bad request body"),
            ("GET", "/runs/abc/report", "", 400, "not a run id"),
            ("GET", "/runs/-3/report", "", 400, "not a run id"),
            ("GET", "/runs/99/report", "", 404, "no run 99"),
            ("GET", "/runs/1/export/exe", "", 400, "not an export format"),
            ("GET", "/units/..%2F..%2Fetc/history.svg", "", 400, "serial number"),
            ("GET", "/etc/passwd", "", 404, "no such page"),
        ];
        for (method, path, body, code, says) in cases {
            let r = s.page(method, path, None, body).await;
            assert_eq!(r.status, code, "{method} {path}: {}", r.body);
            assert!(r.error().contains(says), "{method} {path}: {}", r.error());
        }
        let big = format!(r#"{{"reason":"{}"}}"#, "x".repeat(40_000));
        assert_eq!(s.page("POST", "/api/abort", None, &big).await.status, 413);
        let r = s.page("GET", "/units/SN0001/history.svg", None, "").await;
        assert_eq!(r.status, 404, "{}", r.body);
        // Nothing of the above reached the job runner.
        assert!(s.commands.lock().unwrap().is_empty(), "{:?}", s.commands.lock().unwrap());
        s.cancel.cancel();
    });
}

/// `station ctl confirm` as it is: one line to the control socket, one reply.
async fn ctl_confirm(socket: &Path) -> serde_json::Value {
    let stream = tokio::net::UnixStream::connect(socket).await.unwrap();
    let (r, mut w) = stream.into_split();
    let mut lines = BufReader::new(r).lines();
    let greeting = lines.next_line().await.unwrap().unwrap();
    assert!(greeting.contains("\"version\""), "{greeting}");
    w.write_all(b"{\"class\":\"confirm\"}\n").await.unwrap();
    serde_json::from_str(&lines.next_line().await.unwrap().unwrap()).unwrap()
}

fn prompt(id: u64) -> Prompt {
    Prompt {
        run: 1,
        id,
        step: 2,
        text: "put the unit with its +Y face up".into(),
        confirm: true,
        up: Some("+Y".into()),
        turn_deg: None,
        rate_deg_s: None,
    }
}

async fn wait_prompting(hub: &Hub) {
    let mut st = hub.watch_status();
    tokio::time::timeout(Duration::from_secs(5), st.wait_for(|s| s.state == State::WaitingConfirm))
        .await
        .expect("the prompt is published")
        .unwrap();
}

#[test]
fn one_confirm_per_prompt_whether_from_the_page_or_the_socket() {
    rt().block_on(async {
        let s = serve(true, false).await;
        let dir = tempfile::tempdir().unwrap();
        let socket = dir.path().join("station.sock");
        let listener = station::control::server::bind(&socket).unwrap();
        tokio::spawn(station::control::server::serve(listener, socket.clone(), s.hub.clone(), s.cancel.clone()));

        // The page first: its confirm ends the wait; the socket's is told it came too late.
        let (hub, cancel) = (s.hub.clone(), s.cancel.clone());
        let waiting = tokio::spawn(async move { hub.prompt_and_wait(prompt(1), &cancel).await });
        wait_prompting(&s.hub).await;
        let r = s.page("POST", "/api/confirm", Some(TOKEN), "{}").await;
        assert_eq!(r.status, 200, "{}", r.body);
        assert_eq!(r.json()["class"], "status");
        assert_eq!(r.json()["state"], "running", "the prompt is taken at once");
        tokio::time::timeout(Duration::from_secs(5), waiting)
            .await
            .expect("the wait ends")
            .unwrap()
            .expect("confirmed");
        let late = ctl_confirm(&socket).await;
        assert_eq!(late["class"], "error", "{late}");
        assert!(late["message"].as_str().unwrap().contains("prompt 1 was already confirmed"), "{late}");

        // The socket first: the page is told.
        let (hub, cancel) = (s.hub.clone(), s.cancel.clone());
        let waiting = tokio::spawn(async move { hub.prompt_and_wait(prompt(2), &cancel).await });
        wait_prompting(&s.hub).await;
        let first = ctl_confirm(&socket).await;
        assert_eq!(first["class"], "status", "{first}");
        tokio::time::timeout(Duration::from_secs(5), waiting)
            .await
            .expect("the wait ends")
            .unwrap()
            .expect("confirmed");
        let r = s.page("POST", "/api/confirm", Some(TOKEN), "{}").await;
        assert_eq!(r.status, 409, "{}", r.body);
        assert!(r.error().contains("prompt 2 was already confirmed"), "{}", r.error());

        // Both at once, many times over: exactly one wins each prompt.
        for id in 3..23 {
            let (hub, cancel) = (s.hub.clone(), s.cancel.clone());
            let waiting = tokio::spawn(async move { hub.prompt_and_wait(prompt(id), &cancel).await });
            wait_prompting(&s.hub).await;
            let (a, b) = tokio::join!(s.page("POST", "/api/confirm", Some(TOKEN), "{}"), ctl_confirm(&socket));
            let page_won = a.status == 200;
            let socket_won = b["class"] == "status";
            assert!(page_won != socket_won, "prompt {id}: page {} / socket {b}", a.status);
            tokio::time::timeout(Duration::from_secs(5), waiting)
                .await
                .expect("the wait ends")
                .unwrap()
                .expect("confirmed");
        }
        s.cancel.cancel();
    });
}
