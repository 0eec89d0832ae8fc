//! The routes: the page, its live feed, the actions (the control socket's
//! requests) and the history.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use serde::Deserialize;
use tokio::sync::broadcast::error::RecvError;

use super::auth::{RequestHead, COOKIE};
use super::state::WebState;
use crate::control::{Message, Request as ControlRequest, RunMode, Stage, StartRequest, UnitRequest};

type Shared = Arc<WebState>;

/// No request body of the page comes near this.
const MAX_BODY: usize = 16 * 1024;
/// How often a page is sent the status and the newest estimate at most:
/// the simulator at 50x makes 50 estimates a second, a person reads four.
const FEED_INTERVAL: Duration = Duration::from_millis(250);

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const APP_CSS: &str = include_str!("assets/app.css");

/// The page's own CSP: its files only, no inline script.
const PAGE_CSP: &str =
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; \
     frame-ancestors 'none'; base-uri 'none'; form-action 'self'";
/// The certificate: self-contained HTML with inline CSS and SVG, no scripts.
const REPORT_CSP: &str = "default-src 'none'; style-src 'unsafe-inline'; img-src data:; frame-ancestors 'none'";

pub fn router(state: Shared) -> Router {
    Router::new()
        .route("/", get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }))
        .route("/app.js", get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }))
        .route("/app.css", get(|| async { asset("text/css; charset=utf-8", APP_CSS) }))
        .route("/api/status", get(status))
        .route("/api/events", get(events))
        .route("/api/confirm", post(confirm))
        .route("/api/abort", post(abort))
        .route("/api/start", post(start))
        .route("/api/login", post(login))
        .route("/api/runs", get(runs))
        .route("/runs/{id}/report", get(report))
        .route("/runs/{id}/export/{format}", get(export))
        .route("/units/{serial}/history.svg", get(history_svg))
        .fallback(|| async { error(StatusCode::NOT_FOUND, "no such page") })
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// Every request: the access rules first, then the handler, then the
/// headers every response carries.
async fn guard(State(st): State<Shared>, req: Request, next: Next) -> Response {
    let public = matches!(req.uri().path(), "/" | "/app.js" | "/app.css" | "/api/login");
    let h = req.headers();
    let text = |name: header::HeaderName| h.get(name).and_then(|v| v.to_str().ok());
    let head = RequestHead {
        method: req.method().as_str(),
        host: text(header::HOST),
        origin: text(header::ORIGIN),
        fetch_site: h.get("sec-fetch-site").and_then(|v| v.to_str().ok()),
        authorization: text(header::AUTHORIZATION),
        cookie: text(header::COOKIE),
        content_type: text(header::CONTENT_TYPE),
    };
    let mut resp = match st.access.decide(&head, public) {
        Ok(()) => next.run(req).await,
        Err(r) => error(StatusCode::from_u16(r.status).unwrap_or(StatusCode::FORBIDDEN), &r.message),
    };
    let hs = resp.headers_mut();
    hs.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    hs.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    hs.insert(header::REFERRER_POLICY, HeaderValue::from_static("no-referrer"));
    hs.entry(header::CONTENT_SECURITY_POLICY).or_insert(HeaderValue::from_static(PAGE_CSP));
    hs.entry(header::CACHE_CONTROL).or_insert(HeaderValue::from_static("no-store"));
    resp
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

fn error(code: StatusCode, message: &str) -> Response {
    (code, axum::Json(serde_json::json!({ "error": message }))).into_response()
}

fn json<T: serde::Serialize>(v: &T) -> Response {
    match serde_json::to_value(v) {
        Ok(v) => axum::Json(v).into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, &format!("cannot encode the reply: {e}")),
    }
}

/// The control socket's answer, as HTTP: an `error` reply is a conflict
/// with the station's state (nothing to confirm, a run in progress).
fn reply(msg: Message) -> Response {
    match msg {
        Message::Error(e) => error(StatusCode::CONFLICT, &e.message),
        other => json(&other),
    }
}

/// A JSON body (empty is `{}`), with a message that says what is wrong.
fn body<T: serde::de::DeserializeOwned>(bytes: &Bytes) -> Result<T, Response> {
    let bytes: &[u8] = if bytes.iter().all(u8::is_ascii_whitespace) { b"{}" } else { bytes };
    serde_json::from_slice(bytes).map_err(|e| error(StatusCode::BAD_REQUEST, &format!("bad request body: {e}")))
}

async fn status(State(st): State<Shared>) -> Response {
    json(&st.hub.status())
}

async fn confirm(State(st): State<Shared>) -> Response {
    reply(crate::control::server::handle(&st.hub, ControlRequest::Confirm).await)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AbortBody {
    #[serde(default)]
    reason: Option<String>,
}

async fn abort(State(st): State<Shared>, bytes: Bytes) -> Response {
    let b: AbortBody = match body(&bytes) {
        Ok(b) => b,
        Err(r) => return r,
    };
    let reason = b.reason.filter(|r| !r.trim().is_empty()).map(|r| format!("from the web page: {}", r.trim()));
    if reason.as_ref().is_some_and(|r| r.chars().count() > 500) {
        return error(StatusCode::BAD_REQUEST, "the abort reason is longer than 500 characters");
    }
    let reason = reason.or_else(|| Some("from the web page".into()));
    reply(crate::control::server::handle(&st.hub, ControlRequest::Abort { reason }).await)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StartBody {
    /// Empty or missing: `imu.serial_number`.
    #[serde(default)]
    serial_number: Option<String>,
    #[serde(default)]
    model: Option<String>,
    #[serde(default)]
    stage: Option<Stage>,
    /// Missing: from `table.kind` and the path.
    #[serde(default)]
    mode: Option<RunMode>,
}

async fn start(State(st): State<Shared>, bytes: Bytes) -> Response {
    let b: StartBody = match body(&bytes) {
        Ok(b) => b,
        Err(r) => return r,
    };
    let given = |s: Option<String>| s.map(|s| s.trim().to_string()).filter(|s| !s.is_empty());
    let (serial_number, model) = (given(b.serial_number), given(b.model));
    if let Some(Err(e)) = serial_number.as_deref().map(crate::result::check_serial_number) {
        return error(StatusCode::BAD_REQUEST, &format!("serial number: {e}"));
    }
    if let Some(Err(e)) = model.as_deref().map(crate::result::check_model) {
        return error(StatusCode::BAD_REQUEST, &format!("model: {e}"));
    }
    let unit = (serial_number.is_some() || model.is_some()).then_some(UnitRequest { model, serial_number });
    let req = StartRequest { unit, stage: b.stage.unwrap_or(Stage::Gyro), mode: b.mode, operator: None };
    reply(crate::control::server::handle(&st.hub, ControlRequest::Start(req)).await)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LoginBody {
    token: String,
}

async fn login(State(st): State<Shared>, bytes: Bytes) -> Response {
    let b: LoginBody = match body(&bytes) {
        Ok(b) => b,
        Err(r) => return r,
    };
    if !st.access.needs_token() {
        return json(&serde_json::json!({ "ok": true, "token_needed": false }));
    }
    if !st.access.token_matches(b.token.trim()) {
        return error(StatusCode::UNAUTHORIZED, "wrong token: it is the line in web.token_file");
    }
    // The token passed read_token's rule: a valid cookie value.
    let cookie = format!("{COOKIE}={}; HttpOnly; SameSite=Strict; Path=/", b.token.trim());
    match HeaderValue::from_str(&cookie) {
        Ok(v) => ([(header::SET_COOKIE, v)], axum::Json(serde_json::json!({ "ok": true }))).into_response(),
        Err(_) => error(StatusCode::BAD_REQUEST, "the token cannot travel in a cookie"),
    }
}

/// The live feed: a `live` snapshot (the status and the run's convergence
/// history so far), then `status` when it changed and the newest
/// `estimate`, each at most every [`FEED_INTERVAL`], and every `result`,
/// `warning` and `run_error` (the socket's `error`) as it comes. Ends at shutdown.
async fn events(State(st): State<Shared>) -> Sse<impl futures::Stream<Item = Result<Event, Infallible>>> {
    let mut status = st.hub.watch_status();
    status.mark_changed();
    let feed = Feed {
        events: st.hub.subscribe(),
        status,
        tick: tokio::time::interval(FEED_INTERVAL),
        newest: None,
        queue: std::collections::VecDeque::new(),
        first: true,
        st: st.clone(),
    };
    let stream = futures::stream::unfold(feed, |mut f| async move { f.next().await.map(|e| (Ok(e), f)) });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
}

struct Feed {
    st: Shared,
    events: tokio::sync::broadcast::Receiver<Message>,
    status: tokio::sync::watch::Receiver<crate::control::Status>,
    tick: tokio::time::Interval,
    newest: Option<crate::control::Estimate>,
    queue: std::collections::VecDeque<Event>,
    first: bool,
}

fn event<T: serde::Serialize>(name: &str, v: &T) -> Event {
    Event::default().event(name).data(serde_json::to_string(v).unwrap_or_else(|_| "null".into()))
}

impl Feed {
    async fn next(&mut self) -> Option<Event> {
        if self.first {
            self.first = false;
            let history = self.st.live.history();
            let snapshot = serde_json::json!({
                "status": *self.status.borrow_and_update(),
                "run": history.as_ref().map(|h| h.0),
                "convergence": history.map(|h| h.1),
            });
            return Some(event("live", &snapshot));
        }
        loop {
            if let Some(e) = self.queue.pop_front() {
                return Some(e);
            }
            tokio::select! {
                _ = self.st.cancel.cancelled() => return None,
                _ = self.tick.tick() => {
                    if self.status.has_changed().unwrap_or(false) {
                        let s = self.status.borrow_and_update().clone();
                        self.queue.push_back(event("status", &s));
                    }
                    if let Some(e) = self.newest.take() {
                        self.queue.push_back(event("estimate", &self.st.live.point(&e)));
                    }
                }
                m = self.events.recv() => match m {
                    Ok(Message::Estimate(e)) => self.newest = Some(e),
                    Ok(Message::Result(mut r)) => {
                        r.result = None; // the page fetches the certificate
                        self.queue.push_back(event("result", &r));
                    }
                    Ok(Message::Warning(w)) => self.queue.push_back(event("warning", &w)),
                    Ok(Message::Error(w)) => self.queue.push_back(event("run_error", &w)),
                    // Prompts and progress reach the page folded into the status.
                    Ok(_) => {}
                    Err(RecvError::Lagged(_)) => {}
                    Err(RecvError::Closed) => return None,
                },
            }
        }
    }
}

/// Store work off the async threads.
async fn with_store<T: Send + 'static>(
    st: &Shared,
    f: impl FnOnce(&dyn crate::store::RunStore) -> anyhow::Result<T> + Send + 'static,
) -> Result<T, Response> {
    let store = st.store.clone();
    let done = tokio::task::spawn_blocking(move || {
        let s = store.lock().unwrap_or_else(|e| e.into_inner());
        f(&**s)
    })
    .await;
    match done {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => {
            let missing = e
                .downcast_ref::<crate::store::StoreError>()
                .is_some_and(|e| matches!(e, crate::store::StoreError::NoSuchRun(_)));
            Err(error(if missing { StatusCode::NOT_FOUND } else { StatusCode::CONFLICT }, &format!("{e:#}")))
        }
        Err(e) => Err(error(StatusCode::INTERNAL_SERVER_ERROR, &format!("store task: {e}"))),
    }
}

async fn runs(State(st): State<Shared>) -> Response {
    match with_store(&st, |s| Ok(s.list()?)).await {
        Ok(list) => json(&list),
        Err(r) => r,
    }
}

fn run_id(text: &str) -> Result<i64, Response> {
    text.parse::<i64>()
        .ok()
        .filter(|&id| id > 0)
        .ok_or_else(|| error(StatusCode::BAD_REQUEST, &format!("'{text}' is not a run id (a positive number)")))
}

/// A stored run with its result, as the certificate and the exports see it.
async fn source(st: &Shared, id: &str) -> Result<crate::cli::source::Source, Response> {
    let id = run_id(id)?;
    let spec = st.spec.clone();
    with_store(st, move |s| crate::cli::source::source_in(s, id, None, &spec)).await
}

async fn report(State(st): State<Shared>, Path(id): Path<String>) -> Response {
    let src = match source(&st, &id).await {
        Ok(s) => s,
        Err(r) => return r,
    };
    match crate::report::render_with(&src.result, &src.spec, &src.meta, src.verification.as_ref()) {
        Ok(rep) => (
            [
                (header::CONTENT_TYPE, HeaderValue::from_static("text/html; charset=utf-8")),
                (header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(REPORT_CSP)),
            ],
            rep.html,
        )
            .into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, &format!("cannot render the certificate: {e}")),
    }
}

async fn export(State(st): State<Shared>, Path((id, format)): Path<(String, String)>) -> Response {
    use crate::export::Format;
    let (fmt, ext, content_type) = match format.as_str() {
        "json" => (Format::Json, "json", "application/json"),
        "csv" => (Format::Csv, "csv", "text/csv; charset=utf-8"),
        "comp" => (Format::Comp, "comp", "text/plain; charset=utf-8"),
        _ => return error(StatusCode::BAD_REQUEST, &format!("'{format}' is not an export format: json, csv or comp")),
    };
    let src = match source(&st, &id).await {
        Ok(s) => s,
        Err(r) => return r,
    };
    if fmt == Format::Comp {
        let problems = crate::report::compensation_objections(&src.result, &src.spec);
        if !problems.is_empty() {
            return error(
                StatusCode::CONFLICT,
                &format!(
                    "no compensation file from this result: {}; (`station results export --force` writes one, marked)",
                    problems.join("; ")
                ),
            );
        }
    }
    let text = match crate::export::export(&src.result, fmt) {
        Ok(t) => t,
        Err(e) => return error(StatusCode::CONFLICT, &e.to_string()),
    };
    // The serial number passed the rule when the run began; checked again, it names the file.
    let serial = &src.result.imu.serial_number;
    let stem =
        if crate::result::check_serial_number(serial).is_ok() { format!("{serial}-{}", src.name) } else { src.name };
    let disposition = format!("attachment; filename=\"{stem}.{ext}\"");
    let disposition = HeaderValue::from_str(&disposition).unwrap_or(HeaderValue::from_static("attachment"));
    let mut headers = HeaderMap::new();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    headers.insert(header::CONTENT_DISPOSITION, disposition);
    (headers, text).into_response()
}

async fn history_svg(State(st): State<Shared>, Path(serial): Path<String>) -> Response {
    if let Err(e) = crate::result::check_serial_number(&serial) {
        return error(StatusCode::BAD_REQUEST, &format!("serial number: {e}"));
    }
    let who = serial.clone();
    let entries = match with_store(&st, move |s| crate::report::history::stored_entries(s, &who)).await {
        Ok(e) => e,
        Err(r) => return r,
    };
    if entries.is_empty() {
        return error(StatusCode::NOT_FOUND, &format!("no calibration of '{serial}' with a result yet"));
    }
    match crate::report::analyse(&serial, &entries).trend_svg() {
        Ok(svg) => ([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, &format!("drawing the trend plot: {e}")),
    }
}
