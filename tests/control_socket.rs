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
    let start =
        Request::Start(station::control::StartRequest { unit: None, stage: station::control::Stage::Gyro, mode: None });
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
