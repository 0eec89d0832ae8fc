//! The daemon's watchdog during the long computations (issue "A station
//! that never hangs"): the final passes over the capture send WATCHDOG=1 as
//! they move, so systemd's WatchdogSec never kills a run that is computing,
//! and a computation that stops moving stops the pings.

use std::os::unix::net::UnixDatagram;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod station_support;

use station::config::Config;
use station::control::{Hub, Stage, State};
use station::daemon::{JobSpec, Station};
use station::result::UnitIdent;
use tokio_util::sync::CancellationToken;

#[test]
fn the_final_passes_over_the_capture_feed_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let notify = dir.path().join("notify");
    let rx = UnixDatagram::bind(&notify).unwrap();
    // This test binary is its own process: the environment is the daemon's, as under systemd.
    std::env::set_var("NOTIFY_SOCKET", &notify);
    std::env::set_var("WATCHDOG_USEC", "40000");
    std::env::remove_var("WATCHDOG_PID");

    let pings: Arc<Mutex<Vec<Instant>>> = Arc::default();
    let collector = {
        let pings = pings.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 512];
            rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            while let Ok(n) = rx.recv(&mut buf) {
                let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
                if msg.lines().any(|l| l == "WATCHDOG=1") {
                    pings.lock().unwrap().push(Instant::now());
                }
                if msg.contains("STATUS=idle") {
                    break;
                }
            }
        })
    };

    let mut cfg = station_support::in_dir(Config::default(), dir.path());
    // The run itself only has to get to its final passes: at 200x, not the default 50x.
    cfg.sim.speedup = 200.0;
    let rt = station_support::rt();
    let (rr, finishing) = rt.block_on(async move {
        let (hub, _cmds) = Hub::new();
        let mut status = hub.watch_status();
        // When the station was in its final pass.
        let window = tokio::spawn(async move {
            let (mut from, mut to) = (None, None);
            while status.changed().await.is_ok() {
                let st = status.borrow_and_update().state;
                match (st, from) {
                    (State::Finishing, None) => from = Some(Instant::now()),
                    (State::Idle, Some(_)) => {
                        to = Some(Instant::now());
                        break;
                    }
                    _ => {}
                }
            }
            from.zip(to)
        });
        let station = Station::open(cfg, hub).unwrap();
        let unit = UnitIdent { model: "RLG-IMU".into(), serial_number: "SN-WD".into() };
        let run = station.run_job(
            JobSpec { stage: Stage::Gyro, mode: None, unit, operator: None },
            CancellationToken::new(),
            CancellationToken::new(),
        );
        let rr = tokio::time::timeout(Duration::from_secs(180), run).await.expect("the run hangs");
        (rr, window.await.unwrap())
    });
    collector.join().unwrap();
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let (from, to) = finishing.expect("the run went through its final pass");
    let during: Vec<Instant> = pings.lock().unwrap().iter().copied().filter(|t| *t >= from && *t <= to).collect();
    let took = to - from;
    eprintln!("final passes: {took:?}, {} WATCHDOG=1 during them", during.len());
    // WATCHDOG_USEC 40 ms: pings due every 20 ms, sent at most every 10 ms;
    // a final pass of `took` gives about took / 10 ms (a quarter of that is asked).
    let expected = (took.as_secs_f64() / 0.010) as usize;
    assert!(
        during.len() * 4 >= expected && !during.is_empty(),
        "{} pings in {took:?} of final passes (about {expected} expected)",
        during.len()
    );
}
