//! The daemon's watchdog during the long computations (issue "A station
//! that never hangs"): the final passes over the capture send WATCHDOG=1 as
//! they move, so systemd's WatchdogSec never kills a run that is computing,
//! and a computation that stops moving stops the pings.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod station_support;

use station::config::Config;
use station::control::{Hub, Stage, State};
use station::daemon::{JobSpec, Station};
use station::result::UnitIdent;
use tokio_util::sync::CancellationToken;

/// The longest the run may take here (at 200x it needs about a minute on a loaded machine).
const RUN_LIMIT: Duration = Duration::from_secs(180);

/// What the fake systemd heard: the WATCHDOG=1 times and the STATUS= lines.
#[derive(Default)]
struct Heard {
    pings: Vec<Instant>,
    statuses: Vec<String>,
}

#[test]
fn the_final_passes_over_the_capture_feed_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let notify = dir.path().join("notify");
    let rx = UnixDatagram::bind(&notify).unwrap();
    // This test binary is its own process: the environment is the daemon's, as under systemd.
    std::env::set_var("NOTIFY_SOCKET", &notify);
    std::env::set_var("WATCHDOG_USEC", "40000");
    std::env::remove_var("WATCHDOG_PID");

    // The collector ends at "STATUS=idle", when told to stop, or past the
    // run's limit: every wait in this test is bounded.
    let heard: Arc<Mutex<Heard>> = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let collector = {
        let (heard, stop) = (heard.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 512];
            rx.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
            let t0 = Instant::now();
            while !stop.load(Ordering::Relaxed) && t0.elapsed() < RUN_LIMIT + Duration::from_secs(30) {
                let Ok(n) = rx.recv(&mut buf) else { continue };
                let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
                let mut h = heard.lock().unwrap();
                if msg.lines().any(|l| l == "WATCHDOG=1") {
                    h.pings.push(Instant::now());
                }
                if let Some(st) = msg.lines().find_map(|l| l.strip_prefix("STATUS=")) {
                    h.statuses.push(st.to_string());
                    if st.starts_with("idle") {
                        break;
                    }
                }
            }
        })
    };

    let mut cfg = station_support::in_dir(Config::default(), dir.path());
    // The run itself only has to get to its final passes: at 200x, not the default 50x.
    cfg.sim.speedup = 200.0;
    let rt = station_support::rt();
    let (hub, _cmds) = Hub::new();
    let outcome = rt.block_on(async {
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
        let station = Station::open(cfg, hub.clone()).unwrap();
        let unit = UnitIdent { model: "RLG-IMU".into(), serial_number: "SN-WD".into() };
        let (abort, shutdown) = (CancellationToken::new(), CancellationToken::new());
        let run = station.run_job(
            JobSpec { stage: Stage::Gyro, mode: None, unit, operator: None },
            abort.clone(),
            shutdown.clone(),
        );
        match tokio::time::timeout(RUN_LIMIT, run).await {
            Ok(rr) => {
                // Idle is set right after the result: seconds at most.
                let finishing = tokio::time::timeout(Duration::from_secs(10), window).await;
                Some((rr, finishing.ok().and_then(Result::ok).flatten()))
            }
            Err(_) => {
                abort.cancel();
                shutdown.cancel();
                window.abort();
                None
            }
        }
    });
    let Some((rr, finishing)) = outcome else {
        // The failure path: stop listening, leave the runtime (a final pass
        // still computing is left behind after a bounded wait), say what was seen.
        stop.store(true, Ordering::Relaxed);
        let status = hub.status();
        drop(rt);
        let _ = collector.join();
        let h = heard.lock().unwrap();
        panic!(
            "the run did not end within {RUN_LIMIT:?}: state {:?}, progress {:?}; {} WATCHDOG=1 heard, the last STATUS= lines {:?}",
            status.state,
            status.progress,
            h.pings.len(),
            &h.statuses[h.statuses.len().saturating_sub(5)..]
        );
    };
    collector.join().unwrap();
    assert_eq!(rr.status, "completed", "{:?}", rr.reason);
    let (from, to) = finishing.expect("the run went through its final pass, then idle");
    let during: Vec<Instant> = heard.lock().unwrap().pings.iter().copied().filter(|t| *t >= from && *t <= to).collect();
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
