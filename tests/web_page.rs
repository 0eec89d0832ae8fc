//! The page in headless Chromium against a running simulated station: the
//! real `station daemon` (the simulated IMU on a pty, the simulated table
//! on loopback TCP, `[web]` on loopback), a run started from the page, the
//! step and the 1-sigma changing on the page, every operator prompt shown
//! and confirmed by a mouse click on the page, the run completed, and its
//! certificate opened from the run list.
//!
//! Chromium is driven over the DevTools protocol (`--remote-debugging-port`,
//! a websocket on loopback). Needs Chromium (`apt-get install -y chromium`;
//! `bash .ci/test` installs it); it fails, saying so, without it.
//! The screenshots go to `target/tmp/web_page/` (live.png is docs/web-live.png).

mod web_support;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use station::config::Config;
use tokio_tungstenite::tungstenite::Message as WsMessage;

/// Kills a child process when the test ends, however it ends.
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The default simulated station (the lab path with its three operator
/// re-mounts) with prompts left to the page, under `dir`.
fn config(dir: &Path, web: SocketAddr) -> Config {
    let mut cfg = Config::default();
    cfg.capture.dir = dir.join("captures");
    cfg.store.database = dir.join("station.db");
    cfg.store.results_dir = dir.join("results");
    cfg.control.socket = dir.join("station.sock");
    // The simulated operator turns the unit; the page must confirm each prompt.
    cfg.control.auto_confirm = Some(false);
    cfg.web.listen = web.to_string();
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

/// A small DevTools protocol client: one page session on a browser socket.
struct Cdp {
    ws: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    next: u64,
    session: Option<String>,
}

impl Cdp {
    async fn connect(url: &str) -> Self {
        let (ws, _) = tokio_tungstenite::connect_async(url).await.expect("DevTools websocket");
        Self { ws, next: 1, session: None }
    }

    async fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next;
        self.next += 1;
        let mut msg = json!({ "id": id, "method": method, "params": params });
        if let Some(s) = &self.session {
            msg["sessionId"] = json!(s);
        }
        self.ws.send(WsMessage::Text(msg.to_string().into())).await.expect("send to Chromium");
        loop {
            let m = tokio::time::timeout(Duration::from_secs(30), self.ws.next())
                .await
                .unwrap_or_else(|_| panic!("Chromium did not answer {method}"))
                .expect("the DevTools socket closed")
                .expect("DevTools socket");
            let WsMessage::Text(text) = m else { continue };
            let v: Value = serde_json::from_str(&text).unwrap();
            if v["id"] == json!(id) {
                if let Some(e) = v.get("error") {
                    panic!("{method}: {e}");
                }
                return v["result"].clone();
            }
        }
    }

    /// A new page at `url`, and this client attached to it.
    async fn open(&mut self, url: &str) {
        let t = self.call("Target.createTarget", json!({ "url": "about:blank" })).await;
        let target = t["targetId"].as_str().unwrap().to_string();
        let s = self.call("Target.attachToTarget", json!({ "targetId": target, "flatten": true })).await;
        self.session = Some(s["sessionId"].as_str().unwrap().to_string());
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": 1280, "height": 1500, "deviceScaleFactor": 1, "mobile": false }),
        )
        .await;
        self.call("Page.enable", json!({})).await;
        self.call("Page.navigate", json!({ "url": url })).await;
    }

    /// The value of a JavaScript expression in the page.
    async fn eval(&mut self, expr: &str) -> Value {
        let r = self
            .call("Runtime.evaluate", json!({ "expression": expr, "returnByValue": true, "awaitPromise": true }))
            .await;
        if let Some(e) = r.get("exceptionDetails") {
            panic!("{expr}: {e}");
        }
        r["result"]["value"].clone()
    }

    async fn text(&mut self, selector: &str) -> String {
        let v = self.eval(&format!("(document.querySelector({selector:?}) || {{}}).textContent || ''")).await;
        v.as_str().unwrap_or("").to_string()
    }

    /// Wait until `expr` is truthy; its value.
    async fn wait_for(&mut self, expr: &str, limit: Duration, what: &str) -> Value {
        let t = Instant::now();
        loop {
            let v = self.eval(expr).await;
            if !(v.is_null() || v == json!(false) || v == json!("") || v == json!(0)) {
                return v;
            }
            assert!(t.elapsed() < limit, "the page did not show {what} within {limit:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// A real mouse click at the middle of the element.
    async fn click(&mut self, selector: &str) {
        let r = self
            .eval(&format!(
                "(() => {{ const e = document.querySelector({selector:?}); if (!e) return null; \
                 e.scrollIntoView({{block: 'center'}}); const r = e.getBoundingClientRect(); \
                 return [r.x + r.width / 2, r.y + r.height / 2]; }})()"
            ))
            .await;
        let (x, y) = (r[0].as_f64().unwrap_or_else(|| panic!("no {selector} to click")), r[1].as_f64().unwrap());
        for kind in ["mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({ "type": kind, "x": x, "y": y, "button": "left", "clickCount": 1 }),
            )
            .await;
        }
    }

    async fn screenshot(&mut self, path: &Path) {
        let r = self.call("Page.captureScreenshot", json!({ "format": "png" })).await;
        std::fs::write(path, base64_decode(r["data"].as_str().unwrap())).unwrap();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=' && !c.is_ascii_whitespace()).collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (i, &c)| acc | (val(c) as u32) << (18 - 6 * i));
        let take = chunk.len() - 1;
        out.extend_from_slice(&n.to_be_bytes()[1..1 + take]);
    }
    out
}

/// Headless Chromium with its DevTools socket on loopback; its websocket URL.
fn start_chromium(profile: &Path) -> (Reaper, String) {
    let mut child = Command::new(web_support::chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("about:blank")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start chromium");
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let url = loop {
        match lines.next() {
            Some(Ok(l)) => {
                if let Some(u) = l.split("DevTools listening on ").nth(1) {
                    break u.trim().to_string();
                }
            }
            _ => panic!("chromium exited without its DevTools socket"),
        }
    };
    // Keep draining its stderr so that it never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (Reaper(child), url)
}

fn wait_http(addr: SocketAddr) {
    let t = Instant::now();
    while std::net::TcpStream::connect(addr).is_err() {
        assert!(t.elapsed() < Duration::from_secs(20), "the daemon's page server did not come up on {addr}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn out_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("web_page");
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_run_followed_prompted_and_certified_in_the_browser() {
    let dir = tempfile::tempdir().unwrap();
    let web: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let cfg = config(dir.path(), web);
    let remounts = station::path::compile(&cfg.path, &cfg.table)
        .iter()
        .filter(|op| matches!(op, station::path::Op::Reorient { .. }))
        .count();
    assert!(remounts >= 1, "the default path has operator re-mounts");
    let cfg_path = dir.path().join("station.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).unwrap();
    let daemon = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["daemon", "--config"])
        .arg(&cfg_path)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("daemon.log")).unwrap())
        .spawn()
        .expect("start station daemon");
    let _daemon = Reaper(daemon);
    wait_http(web);
    let (_chromium, devtools) = start_chromium(&dir.path().join("chromium"));
    let shots = out_dir();

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let mut page = Cdp::connect(&devtools).await;
        page.open(&format!("http://{web}/")).await;
        page.wait_for(
            "document.getElementById('link') && document.getElementById('link').textContent === 'live'",
            Duration::from_secs(20),
            "its live feed connected",
        )
        .await;
        assert_eq!(page.text("#state").await, "idle");

        // Start the run from the page.
        page.eval("document.getElementById('start-serial').value = 'SN0042'").await;
        page.click("#start-button").await;
        page.wait_for(
            "document.getElementById('unit').textContent.startsWith('SN0042')",
            Duration::from_secs(20),
            "the started run's unit",
        )
        .await;

        // Follow it: steps and sigmas as the page shows them; confirm each prompt by a click.
        let mut steps: Vec<String> = Vec::new();
        let mut gyro_bias_sigma: Vec<String> = Vec::new();
        let mut prompts: Vec<String> = Vec::new();
        let mut live_shot = false;
        let t = Instant::now();
        loop {
            assert!(t.elapsed() < Duration::from_secs(600), "the run did not end on the page within 10 minutes");
            let step = page.text("#step").await;
            if step.starts_with("step ") && steps.last() != Some(&step) {
                steps.push(step.clone());
            }
            let sigma = page.text("[data-family='gyro.bias.']").await;
            if !sigma.is_empty() && gyro_bias_sigma.last() != Some(&sigma) {
                gyro_bias_sigma.push(sigma);
            }
            let prompting = page.eval("!document.getElementById('prompt').hidden").await == json!(true);
            if prompting {
                let text = page.text("#prompt-text").await;
                if prompts.is_empty() {
                    page.screenshot(&shots.join("prompt.png")).await;
                }
                prompts.push(text);
                page.click("#confirm-button").await;
                page.wait_for(
                    "document.getElementById('prompt').hidden",
                    Duration::from_secs(20),
                    "the prompt gone after its confirm",
                )
                .await;
            }
            if !live_shot && prompts.len() >= 2 && !prompting && gyro_bias_sigma.len() > 20 {
                page.screenshot(&shots.join("live.png")).await;
                live_shot = true;
            }
            let outcome = page.text("#outcome").await;
            if outcome.contains(": completed") || outcome.contains(": failed") || outcome.contains(": aborted") {
                assert!(outcome.starts_with("run 1: completed"), "the run's outcome on the page: {outcome}");
                break;
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        eprintln!("steps seen: {steps:?}");
        eprintln!(
            "gyro bias 1-sigma seen: {} values, first {:?}, last {:?}",
            gyro_bias_sigma.len(),
            gyro_bias_sigma.first(),
            gyro_bias_sigma.last()
        );
        eprintln!("prompts confirmed on the page: {prompts:?}");
        assert!(steps.len() >= 3, "the page showed the step changing: {steps:?}");
        assert!(gyro_bias_sigma.len() >= 5, "the page showed the 1-sigma changing: {gyro_bias_sigma:?}");
        let number = |s: &str| s.split_whitespace().next().and_then(|n| n.parse::<f64>().ok());
        let first = gyro_bias_sigma.iter().find_map(|s| number(s)).expect("a number");
        let last = number(gyro_bias_sigma.last().unwrap()).expect("a number");
        assert!(last < first / 2.0, "the gyro bias 1-sigma converged on the page: {first} -> {last}");
        assert_eq!(prompts.len(), remounts, "every re-mount prompted on the page and confirmed there: {prompts:?}");
        assert!(prompts.iter().all(|p| p.contains("face up")), "the re-mount prompts: {prompts:?}");
        assert!(live_shot, "a screenshot of the live view");
        let plotted = page.eval("document.querySelectorAll('#plots canvas').length").await;
        assert!(plotted.as_u64().unwrap_or(0) >= 4, "convergence plots per family: {plotted}");

        // The run list holds the run; its certificate opens from there.
        page.wait_for(
            "document.querySelector('#runs tr[data-run=\"1\"] a.certificate')",
            Duration::from_secs(20),
            "the run's certificate link",
        )
        .await;
        page.click("#runs tr[data-run='1'] a.certificate").await;
        page.wait_for(
            "location.pathname === '/runs/1/report' && document.readyState === 'complete'",
            Duration::from_secs(30),
            "the certificate",
        )
        .await;
        let body = page.eval("document.body.innerText").await;
        let body = body.as_str().unwrap_or("");
        assert!(body.contains("SN0042"), "the certificate names the unit");
        assert!(body.contains("PASS"), "the certificate's verdicts");
        let svgs = page.eval("document.querySelectorAll('svg').length").await.as_u64().unwrap_or(0);
        assert!(svgs >= 5, "the certificate's plots: {svgs}");
        page.screenshot(&shots.join("certificate.png")).await;
    });
}
