//! The path executor against a scripted world: operator prompts, the motion
//! check from the gyro counts, and dwells on the IMU clock.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use station::config::{Config, TableKind};
use station::control::{Hub, Message, RunMode};
use station::path::executor::{ExecError, Executor, ImuState, OperatorHands};
use station::path::{BodyAxis, Op, PathConfig, Step, Turn, TurnAxis};
use station_drivers::table::{Acutrol, ClientOptions, MockLink, TableClient};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

/// A unit on a leveled base: turns about the vertical as the hands ask,
/// times `turn_factor`; 0.1 s of IMU time per tick.
#[derive(Default)]
struct World {
    up: [f64; 3],
    remaining_deg: f64,
    rate_deg_s: f64,
    turn_factor: f64,
    turns_asked: Vec<f64>,
    /// Ticks left of a re-mount (the unit is picked up: not still).
    remount_ticks: u32,
}

struct Hands(Arc<Mutex<World>>);

impl OperatorHands for Hands {
    fn perform(&self, op: &Op) {
        let mut w = self.0.lock().unwrap();
        match op {
            Op::Turn { deg, rate_deg_s, .. } => {
                w.turns_asked.push(*deg);
                w.remaining_deg = deg * w.turn_factor;
                w.rate_deg_s = *rate_deg_s;
            }
            Op::Reorient { up, .. } => {
                w.up = up.vector();
                w.remount_ticks = 30;
            }
            _ => {}
        }
    }
}

fn spawn_world(world: Arc<Mutex<World>>, tx: watch::Sender<ImuState>, stop: CancellationToken) {
    tokio::spawn(async move {
        let mut st = ImuState { connected: true, ..Default::default() };
        let dt = 0.1;
        let per_tick = 200; // 2000 Hz
        while !stop.is_cancelled() {
            {
                let mut w = world.lock().unwrap();
                let step = (w.rate_deg_s * dt).min(w.remaining_deg.abs()) * w.remaining_deg.signum();
                w.remaining_deg -= step;
                let moving = step != 0.0 || w.remount_ticks > 0;
                w.remount_ticks = w.remount_ticks.saturating_sub(1);
                for i in 0..3 {
                    // Right-handed about up; 0.9 arcsec per gyro pulse, 1e-5 m/s per accel pulse.
                    st.gyro_sum[i] += (step * 3600.0 / 0.9 * w.up[i]).round() as i64;
                    st.accel_sum[i] += (9.8 * dt / 1e-5 * w.up[i]).round() as i64;
                }
                st.still = !moving;
                if moving {
                    st.last_motion_t_s = st.t_s;
                }
            }
            st.t_s += dt;
            st.samples += per_tick;
            tx.send_replace(st.clone());
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    });
}

fn operator_config() -> Config {
    let mut cfg = Config::default();
    cfg.table.kind = TableKind::None;
    cfg.path = PathConfig {
        name: "test".into(),
        align_s: 10.0,
        steps: vec![Step {
            name: "1".into(),
            inner_deg: None,
            outer_deg: None,
            up: Some(BodyAxis::PlusX),
            inner_axis: None,
            mark_axis: None,
            settle_s: 2.0,
            turns: vec![Turn { axis: TurnAxis::Vertical, deg: 180.0, rate_deg_s: 30.0, dwell_s: 3.0 }],
        }],
    };
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    cfg
}

/// Confirms every prompt once the world has stopped moving.
fn spawn_confirmer(hub: Arc<Hub>, world: Arc<Mutex<World>>, stop: CancellationToken) {
    tokio::spawn(async move {
        while !stop.is_cancelled() {
            let waiting = hub.status().prompt.is_some_and(|p| p.confirm);
            let idle = {
                let w = world.lock().unwrap();
                w.remaining_deg == 0.0 && w.remount_ticks == 0
            };
            if waiting && idle {
                let _ = hub.confirm();
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    });
}

async fn run(turn_factor: f64) -> (Result<station::path::executor::ExecReport, ExecError>, Vec<f64>, Vec<Message>) {
    let cfg = operator_config();
    let (hub, _cmds) = Hub::new();
    let mut events = hub.subscribe();
    let world = Arc::new(Mutex::new(World { up: [0.0, 0.0, 1.0], turn_factor, ..Default::default() }));
    let (tx, rx) = watch::channel(ImuState { connected: true, ..Default::default() });
    let stop = CancellationToken::new();
    spawn_world(world.clone(), tx, stop.clone());
    spawn_confirmer(hub.clone(), world.clone(), stop.clone());
    let hands = Hands(world.clone());
    let exec = Executor::new(&cfg, RunMode::Operator, 1, None, rx, hub.clone(), stop.clone(), Some(&hands));
    let r = tokio::time::timeout(Duration::from_secs(60), exec.run()).await.expect("executor hangs");
    stop.cancel();
    let mut seen = Vec::new();
    while let Ok(m) = events.try_recv() {
        seen.push(m);
    }
    let asked = world.lock().unwrap().turns_asked.clone();
    (r, asked, seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_run_completes_with_prompts_and_checked_turns() {
    let (r, asked, seen) = run(1.0).await;
    let report = r.unwrap();
    assert_eq!(asked, vec![180.0]);
    assert_eq!(report.turns.len(), 1);
    let m = report.turns[0].measured_deg.unwrap();
    assert!((m - 180.0).abs() < 0.5, "measured {m}");
    let prompts: Vec<String> =
        seen.iter().filter_map(|m| if let Message::Prompt(p) = m { Some(p.text.clone()) } else { None }).collect();
    assert_eq!(prompts.len(), 2, "{prompts:?}");
    assert!(prompts[0].contains("+X face up"), "{}", prompts[0]);
    assert!(prompts[1].contains("180 deg counter-clockwise"), "{}", prompts[1]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_turn_short_by_half_is_corrected_once_then_fails_with_the_reason() {
    // Half of every turn: 90 of 180, then 45 of the 90 still missing.
    let (r, asked, _) = run(0.5).await;
    assert_eq!(asked, vec![180.0, 90.0]);
    match r {
        Err(ExecError::Motion { step: 1, reason }) => assert!(reason.contains("+135"), "{reason}"),
        other => panic!("{other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_turn_short_by_a_little_is_corrected_and_the_run_goes_on() {
    // 0.85 of 180 = 153: 27 deg short, beyond the operator tolerance (10 deg + 5 %).
    let (r, asked, _) = run(0.85).await;
    // The correction of 27 deg gets 0.85 * 27 = 23: the total 176 is within tolerance.
    assert_eq!(asked.len(), 2, "{asked:?}");
    assert!((asked[1] - 27.0).abs() < 0.5, "{asked:?}");
    r.unwrap();
}

/// A table that answers every command and is always in position at 0 deg;
/// every line it was sent is in the returned log.
fn scripted_table() -> (MockLink, Arc<Mutex<Vec<String>>>) {
    let link = MockLink::new(|line: &str| {
        Some(
            match line.split_whitespace().next().unwrap_or("") {
                "*IDN?" => "OK Scripted,TABLE-2AX,1,1",
                ":STAT?" => "OK 7",
                ":READ:POS?" | ":READ:RATE?" => "OK 0.000000",
                ":INTERLOCK?" => "OK Closed",
                _ => "OK",
            }
            .to_string(),
        )
    });
    let log = link.log();
    (link, log)
}

/// A unit at rest, 0.1 s of IMU time per tick, whose raw capture stops
/// being written (the writer failed: disk full) at `fail_at_s`.
fn spawn_still_world(tx: watch::Sender<ImuState>, stop: CancellationToken, fail_at_s: f64, why: &'static str) {
    tokio::spawn(async move {
        let mut st = ImuState { connected: true, still: true, last_motion_t_s: -1.0, ..Default::default() };
        while !stop.is_cancelled() {
            st.t_s += 0.1;
            st.samples += 200;
            st.accel_sum[2] += (9.8 * 0.1 / 1e-5) as i64;
            if st.t_s >= fail_at_s {
                st.capture_failed = Some(why.to_string());
            }
            tx.send_replace(st.clone());
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    });
}

/// The capture writer fails 3 s into the alignment (an injected failing
/// writer, as the source reports it: `ImuState::capture_failed`): the run
/// stops there with the writer's reason, the table is stopped
/// (`:MODE:OFF ALL`) and never commanded to move.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_that_cannot_be_written_stops_the_run_with_the_table_off() {
    let mut cfg = Config::default();
    cfg.table.kind = TableKind::Sim;
    cfg.path = PathConfig {
        name: "test".into(),
        align_s: 10.0,
        steps: vec![Step {
            name: "1".into(),
            inner_deg: Some(90.0),
            outer_deg: Some(0.0),
            up: None,
            inner_axis: None,
            mark_axis: None,
            settle_s: 2.0,
            turns: vec![Turn { axis: TurnAxis::Inner, deg: 360.0, rate_deg_s: 30.0, dwell_s: 3.0 }],
        }],
    };
    assert!(cfg.check().is_empty(), "{:?}", cfg.check());
    let (link, log) = scripted_table();
    let mut table = TableClient::connect(Box::new(link), Box::new(Acutrol), ClientOptions::default()).await.unwrap();
    let (hub, _cmds) = Hub::new();
    let (tx, rx) = watch::channel(ImuState { connected: true, ..Default::default() });
    let stop = CancellationToken::new();
    let why = "capture write failed: var/captures/run.bin: No space left on device (os error 28)";
    spawn_still_world(tx, stop.clone(), 3.0, why);
    let exec = Executor::new(&cfg, RunMode::Table, 1, Some(&mut table), rx, hub, stop.clone(), None);
    let r = tokio::time::timeout(Duration::from_secs(60), exec.run()).await.expect("executor hangs");
    stop.cancel();
    match r {
        Err(ExecError::Capture(reason)) => assert_eq!(reason, why),
        other => panic!("expected the capture failure, got {other:?}"),
    }
    let log = log.lock().unwrap().clone();
    assert!(log.iter().any(|l| l == ":MODE:OFF ALL"), "the table was not stopped: {log:?}");
    assert!(!log.iter().any(|l| l.starts_with(":DEM:")), "the table moved after the capture failed: {log:?}");
}
