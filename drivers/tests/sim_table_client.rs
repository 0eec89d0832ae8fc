//! The station's own table client against the simulated table: over
//! loopback TCP and over the table's pty, moves, multi-revolution turns in
//! rate mode, and injected faults that the client must report.
#![allow(clippy::field_reassign_with_default)]

use std::time::Duration;

use station_drivers::sim::{ImuNominal, ServeConfig, SimConfig, SimServer, Site, TableGeometry};
use station_drivers::table::{Acutrol, Axis, ClientOptions, StreamLink, TableClient, TableError};
use tokio_util::sync::CancellationToken;

fn serve(sim: SimConfig) -> SimServer {
    SimServer::start(ServeConfig {
        sim,
        site: Site::new(28.22, 50.0, None),
        nominal: ImuNominal::default(),
        geometry: TableGeometry::default(),
        operator: false,
        table_address: Some("127.0.0.1:0".into()),
        table_pty: true,
        imu_link: None,
        duration_s: None,
    })
    .unwrap()
}

fn fast() -> SimConfig {
    let mut sim = SimConfig::default();
    sim.speedup = 50.0;
    sim
}

fn opts() -> ClientOptions {
    ClientOptions { poll_interval: Duration::from_millis(2), ..ClientOptions::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_moves_and_turns_the_simulated_table_over_tcp() {
    let server = serve(fast());
    let addr = server.table_addr().unwrap().to_string();
    let link = StreamLink::tcp(&addr, Duration::from_secs(2)).await.unwrap();
    let mut c = TableClient::connect(Box::new(link), Box::new(Acutrol), opts()).await.unwrap();
    assert!(c.ident().starts_with("Station-Sim,SIM-2AX"));
    c.prepare(&[Axis::Inner, Axis::Outer]).await.unwrap();
    let cancel = CancellationToken::new();
    let r = c.move_to(Axis::Outer, 270.0, 20.0, &cancel).await.unwrap();
    assert!((r.final_deg - 270.0).abs() < 1e-6 && (r.turned_deg + 90.0).abs() < 1e-6, "{r:?}");
    // A full turn and more in rate mode, ending exactly on the target.
    let r = c.turn(Axis::Inner, -720.0, 50.0, &cancel).await.unwrap();
    assert!(r.final_deg.abs() < 1e-6 || (r.final_deg - 360.0).abs() < 1e-6, "{r:?}");
    assert!((r.turned_deg + 720.0).abs() < 1.0, "{r:?}");
    let r = c.turn(Axis::Outer, 180.0, 30.0, &cancel).await.unwrap();
    assert!((r.final_deg - 90.0).abs() < 1e-6, "{r:?}");
    c.shutdown().await;
    assert_eq!(server.table_command(":INTERLOCK? 2").unwrap(), "OK Open");
    server.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_reports_a_fault_mid_move_and_a_stalled_move() {
    let mut sim = fast();
    sim.faults.table_fault_on_move = Some(1);
    sim.faults.table_stall_on_move = Some(2);
    let server = serve(sim);
    // Over the table's pty this time, as a serial line.
    let tp = server.table_pty_path().unwrap();
    let link = StreamLink::serial(&tp.to_string_lossy(), 9600, Duration::from_secs(2)).unwrap();
    let mut o = opts();
    o.move_timeout_margin_s = 1.0;
    let mut c = TableClient::connect(Box::new(link), Box::new(Acutrol), o).await.unwrap();
    c.prepare(&[Axis::Outer]).await.unwrap();
    let cancel = CancellationToken::new();
    match c.move_to(Axis::Outer, 120.0, 20.0, &cancel).await {
        Err(TableError::Fault { axis: Axis::Outer, .. }) => {}
        other => panic!("expected a fault, got {other:?}"),
    }
    // The client stopped the table; a new run resets the latched fault.
    c.prepare(&[Axis::Outer]).await.unwrap();
    match c.move_to(Axis::Outer, 10.0, 20.0, &cancel).await {
        Err(TableError::Timeout { axis: Axis::Outer, .. }) => {}
        other => panic!("expected a timeout, got {other:?}"),
    }
    server.shutdown();
}

/// A host on a loaded machine reads the table only every 150 ms while the
/// simulation runs at 1000x, where the table would turn 300 deg (at the
/// simulator's 2000 deg/s wall pace) between two reads: the world waits for
/// each read, so the turns come out exactly as asked, by the simulator's
/// own count of the axis angle, not only by the client's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_host_turns_the_fast_simulated_table_exactly_as_asked() {
    let mut sim = SimConfig::default();
    sim.speedup = 1000.0;
    let server = serve(sim);
    let addr = server.table_addr().unwrap().to_string();
    let link = StreamLink::tcp(&addr, Duration::from_secs(2)).await.unwrap();
    let slow = ClientOptions { poll_interval: Duration::from_millis(150), ..ClientOptions::default() };
    let mut c = TableClient::connect(Box::new(link), Box::new(Acutrol), slow).await.unwrap();
    c.prepare(&[Axis::Inner, Axis::Outer]).await.unwrap();
    let cancel = CancellationToken::new();
    for (axis, deg) in [(Axis::Inner, 1620.0), (Axis::Outer, -180.0), (Axis::Inner, -1620.0), (Axis::Outer, 180.0)] {
        let (inner0, outer0) = server.table_angles_deg().unwrap();
        let r = c.turn(axis, deg, 50.0, &cancel).await.unwrap();
        let (inner1, outer1) = server.table_angles_deg().unwrap();
        let turned = if axis == Axis::Inner { inner1 - inner0 } else { outer1 - outer0 };
        assert!((turned - deg).abs() < 0.01, "{axis} asked {deg:+} deg, the table turned {turned:+.3} deg ({r:?})");
        assert!((r.turned_deg - deg).abs() < 0.01, "{axis} asked {deg:+} deg, the client counted {r:?}");
    }
    c.shutdown().await;
    server.shutdown();
}
