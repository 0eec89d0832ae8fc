//! The control socket over a real Unix socket: replies, events, garbage.

use std::os::unix::fs::PermissionsExt;
use std::time::Duration;

use station::control::client::Client;
use station::control::hub::ControlCommand;
use station::control::{server, Hub, Message, Progress, Prompt, Request, State};
use tokio_util::sync::CancellationToken;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

#[test]
fn garbage_gets_an_error_and_the_connection_survives() {
    let rt = rt();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.sock");
    let (hub, mut commands) = Hub::new();
    let cancel = CancellationToken::new();
    let _g = rt.enter();
    let listener = server::bind(&path).unwrap();
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o660);
    rt.spawn(server::serve(listener, path.clone(), hub.clone(), cancel.clone()));
    // A job runner that refuses starts and accepts aborts.
    rt.spawn(async move {
        while let Some(c) = commands.recv().await {
            match c {
                ControlCommand::Start(_, tx) => drop(tx.send(Err("busy".into()))),
                ControlCommand::Abort(_, tx) => drop(tx.send(Ok(Default::default()))),
            }
        }
    });

    let mut c = Client::connect(&path).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    for garbage in ["{", "[]", "{\"class\":\"fly\"}", "\u{1}\u{2}\u{3}", "{\"class\":\"start\",\"stage\":7}", "null"] {
        c.send_raw(&format!("{garbage}\n")).unwrap();
        match c.recv().unwrap() {
            Message::Error(e) => assert!(!e.message.is_empty()),
            m => panic!("{garbage:?} -> {m:?}"),
        }
    }
    // A very long line is refused, the next request still answered.
    c.send_raw(&format!("{}\n", "x".repeat(station::control::MAX_LINE + 10))).unwrap();
    assert!(matches!(c.recv().unwrap(), Message::Error(_)));
    match c.call(&Request::Status).unwrap() {
        Message::Status(s) => assert_eq!(s.state, State::Idle),
        m => panic!("{m:?}"),
    }
    match c.call(&Request::Confirm).unwrap() {
        Message::Error(e) => assert!(e.message.contains("nothing to confirm"), "{}", e.message),
        m => panic!("{m:?}"),
    }
    let start = Request::Start(station::control::StartRequest {
        unit: None,
        stage: station::control::Stage::Gyro,
        mode: None,
        operator: None,
    });
    assert!(matches!(c.call(&start).unwrap(), Message::Error(e) if e.message == "busy"));
    assert!(matches!(c.call(&Request::Abort { reason: None }).unwrap(), Message::Status(_)));

    // A second station cannot take the socket.
    assert!(matches!(server::bind(&path), Err(server::ControlError::InUse { .. })));
    cancel.cancel();
}

#[test]
fn watchers_get_prompts_progress_and_confirm_reaches_the_run() {
    let rt = rt();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.sock");
    let (hub, _commands) = Hub::new();
    let cancel = CancellationToken::new();
    let _g = rt.enter();
    rt.spawn(server::serve(server::bind(&path).unwrap(), path.clone(), hub.clone(), cancel.clone()));

    let mut w = Client::connect(&path).unwrap();
    w.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    assert!(matches!(w.call(&Request::Watch).unwrap(), Message::Status(_)));

    // The run side: progress, then a prompt that waits for a confirm.
    let h = hub.clone();
    let run_cancel = cancel.clone();
    let waiter = rt.spawn(async move {
        h.publish(Message::Progress(Progress { run: 1, step: 2, steps: 6, fraction: 0.5, ..Default::default() }));
        let p = Prompt {
            run: 1,
            id: h.next_prompt_id(),
            step: 2,
            text: "turn".into(),
            confirm: true,
            up: None,
            turn_deg: Some(180.0),
            rate_deg_s: Some(30.0),
        };
        h.prompt_and_wait(p, &run_cancel).await
    });
    match w.recv().unwrap() {
        Message::Progress(p) => assert_eq!((p.step, p.steps), (2, 6)),
        m => panic!("{m:?}"),
    }
    match w.recv().unwrap() {
        Message::Prompt(p) => assert_eq!(p.turn_deg, Some(180.0)),
        m => panic!("{m:?}"),
    }
    // Garbage on the watch connection does not end the watch.
    w.send_raw("not json\n").unwrap();
    assert!(matches!(w.recv().unwrap(), Message::Error(_)));
    let mut c = Client::connect(&path).unwrap();
    match c.call(&Request::Status).unwrap() {
        Message::Status(s) => {
            assert_eq!(s.state, State::WaitingConfirm);
            assert_eq!(s.prompt.unwrap().text, "turn");
        }
        m => panic!("{m:?}"),
    }
    assert!(matches!(c.call(&Request::Confirm).unwrap(), Message::Status(_)));
    assert_eq!(rt.block_on(waiter).unwrap(), Some(()));
    assert!(hub.status().prompt.is_none());
    cancel.cancel();
}

#[test]
fn a_client_is_greeted_with_the_version_and_status_stays_small() {
    use std::io::{BufRead, BufReader, Write};
    let rt = rt();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.sock");
    let (hub, _commands) = Hub::new();
    let cancel = CancellationToken::new();
    let _g = rt.enter();
    rt.spawn(server::serve(server::bind(&path).unwrap(), path.clone(), hub.clone(), cancel.clone()));

    // The raw protocol: the first line is the version, before any request.
    let raw = std::os::unix::net::UnixStream::connect(&path).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut lines = BufReader::new(raw.try_clone().unwrap());
    let mut first = String::new();
    lines.read_line(&mut first).unwrap();
    let v: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert_eq!(v["class"], "version", "{first}");
    assert_eq!(v["proto_major"], station::control::PROTO_MAJOR);
    assert_eq!(v["release"], env!("CARGO_PKG_VERSION"));
    // Unknown fields (a newer client) are ignored; an unknown class is not.
    (&raw).write_all(b"{\"class\":\"status\",\"since\":12,\"verbose\":true}\n").unwrap();
    let mut reply = String::new();
    lines.read_line(&mut reply).unwrap();
    assert!(reply.starts_with("{\"class\":\"status\""), "{reply}");
    (&raw).write_all(b"{\"class\":\"subscribe\"}\n").unwrap();
    reply.clear();
    lines.read_line(&mut reply).unwrap();
    assert!(reply.contains("\"class\":\"error\"") && reply.contains("subscribe"), "{reply}");

    // Before any run: no result to give.
    let mut c = Client::connect(&path).unwrap();
    assert_eq!(c.version().proto_major, station::control::PROTO_MAJOR);
    assert!(
        matches!(c.call(&Request::Result { run: None }).unwrap(), Message::Error(e) if e.message.contains("results list"))
    );

    // A run ends with a full result: the status tells the outcome only.
    let mut result = station::result::CalibrationResult::new(station::result::UnitIdent {
        model: "RLG-IMU".into(),
        serial_number: "SN7".into(),
    });
    result.run.insert("convergence".into(), serde_json::json!(vec![1.0f64; 20_000]));
    hub.publish(Message::Result(station::control::RunResult {
        run: 7,
        status: "completed".into(),
        reason: None,
        result_path: Some("r.json".into()),
        capture_path: None,
        spec_failures: Vec::new(),
        result: Some(std::sync::Arc::new(result.clone())),
    }));
    let status_line = Message::Status(Box::new(match c.call(&Request::Status).unwrap() {
        Message::Status(s) => {
            let last = s.last.clone().expect("the last run's outcome");
            assert_eq!((last.run, last.status.as_str()), (7, "completed"));
            assert!(last.result.is_none());
            *s
        }
        m => panic!("{m:?}"),
    }))
    .to_line();
    assert!(status_line.len() < 2048, "status is {} bytes", status_line.len());
    // The result on its own request, whole.
    match c.call(&Request::Result { run: None }).unwrap() {
        Message::Result(r) => assert_eq!(*r.result.unwrap(), result),
        m => panic!("{m:?}"),
    }
    assert!(
        matches!(c.call(&Request::Result { run: Some(6) }).unwrap(), Message::Error(e) if e.message.contains("results show 6"))
    );
    cancel.cancel();
}
