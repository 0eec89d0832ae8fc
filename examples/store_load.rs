//! The shared store under load, on a local server this example starts
//! itself (a throwaway PostgreSQL cluster on a Unix socket, as the tests):
//!
//! 1. write and read latency per run record for one station: a run's
//!    four writes (begin, capture path, capture digest, finish with a
//!    result file of the usual size) into the station (local SQLite +
//!    outbox), then to the server (`flush`), then read back;
//! 2. queue delivery after an outage: the server stopped, runs stored
//!    meanwhile, the time from the server's return until the queue is empty
//!    (the delivery thread by itself, `store.retry_interval_s` = 1 s);
//! 3. 10 stations writing at once, each its own runs, checked afterwards.
//!
//! ```sh
//! cargo run --release --example store_load            # 200 runs; 10 x 50 runs at once
//! cargo run --release --example store_load -- 500 100 # more
//! ```

#[path = "../tests/pg_support/mod.rs"]
mod pg_support;
#[path = "../tests/report_support/mod.rs"]
mod report_support;

use std::path::Path;
use std::time::{Duration, Instant};

use station::config::{Config, StoreKind};
use station::store::{self, NewRun, RunStatus, RunStore};

fn config(dir: &Path, station: &str, url: &str) -> Config {
    let mut cfg = Config::default();
    cfg.station.name = Some(station.into());
    cfg.store.kind = StoreKind::Postgres;
    cfg.store.database = dir.join(format!("{station}.db"));
    cfg.store.url = url.into();
    cfg.store.retry_interval_s = 1.0;
    cfg
}

fn new_run(serial: &str, cfg_toml: &str) -> NewRun {
    NewRun {
        model: "RLG-IMU".into(),
        serial_number: serial.into(),
        stage: "gyro".into(),
        mode: "mixed".into(),
        config_toml: cfg_toml.into(),
        config_digest: "ab".repeat(32),
        capture_path: None,
        operator: None,
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// One run's four writes; returns its id.
fn store_run(s: &dyn RunStore, i: usize, cfg_toml: &str, result: &str) -> i64 {
    let id = s.begin(&new_run(&format!("SN{:04}", i % 100), cfg_toml)).unwrap();
    s.set_capture(id, Path::new(&format!("captures/SN-run{i}.bin"))).unwrap();
    s.set_capture_digest(id, 200_000_000, &"5a".repeat(32)).unwrap();
    s.finish(id, &RunStatus::Completed, Some(result), Some(Path::new("results/r.json"))).unwrap();
    id
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let runs = args.first().copied().unwrap_or(200);
    let per_station = args.get(1).copied().unwrap_or(50);
    let mut server = pg_support::PgCluster::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg_toml = Config::default().to_toml();
    let result = report_support::synthetic_run(1).to_json_pretty();
    println!(
        "record: config snapshot {} bytes, result {} bytes (a synthetic 30-minute run with its convergence history)",
        cfg_toml.len(),
        result.len()
    );

    // 1. One station: latency per run record.
    let cfg = config(dir.path(), "lab-1", &server.url());
    let s = store::open_station(&cfg).unwrap();
    let (mut local, mut through, mut read, mut ids) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..runs {
        let t0 = Instant::now();
        let id = store_run(&*s, i, &cfg_toml, &result);
        let t1 = Instant::now();
        s.flush().unwrap();
        let t2 = Instant::now();
        let rec = s.get(id).unwrap();
        assert_eq!(rec.status(), RunStatus::Completed);
        read.push(ms(t2.elapsed()));
        local.push(ms(t1 - t0));
        through.push(ms(t2 - t0));
        ids.push(id);
    }
    let t = Instant::now();
    let n = s.list().unwrap().len();
    let list_ms = ms(t.elapsed());
    println!("\n1. one station, {runs} runs of 4 writes each (begin, capture, digest, finish with the result):");
    println!(
        "   stored at the station (SQLite + outbox): median {:.2} ms, 95th {:.2} ms per run",
        pct(&mut local, 0.5),
        pct(&mut local, 0.95)
    );
    println!(
        "   on the server (writes + delivery):       median {:.2} ms, 95th {:.2} ms per run",
        pct(&mut through, 0.5),
        pct(&mut through, 0.95)
    );
    println!(
        "   read back one run (get, with result):   median {:.2} ms, 95th {:.2} ms",
        pct(&mut read, 0.5),
        pct(&mut read, 0.95)
    );
    println!("   list all {n} runs: {list_ms:.1} ms");

    // 2. The server away.
    server.stop();
    let t = Instant::now();
    for i in 0..runs {
        store_run(&*s, i, &cfg_toml, &result);
    }
    let away_ms = ms(t.elapsed());
    let queued = s.health().queued;
    assert_eq!(queued as usize, runs * 4);
    let t = Instant::now();
    server.start_again();
    let restart_ms = ms(t.elapsed());
    let t = Instant::now();
    while s.health().queued > 0 {
        assert!(t.elapsed() < Duration::from_secs(300), "not delivered");
        std::thread::sleep(Duration::from_millis(5));
    }
    let delivered = t.elapsed();
    assert_eq!(s.list().unwrap().len(), 2 * runs);
    println!("\n2. the server stopped; {runs} runs stored meanwhile ({queued} queue entries, {away_ms:.0} ms at the station)");
    println!(
        "   server back ({restart_ms:.0} ms to start it): queue empty {:.0} ms later \
         (waiting up to retry_interval_s = 1 s, then the delivery itself); all {} runs on the server once",
        ms(delivered),
        2 * runs
    );
    drop(s);

    // 3. Ten stations at once.
    const STATIONS: usize = 10;
    let cfgs: Vec<Config> = (0..STATIONS).map(|k| config(dir.path(), &format!("line-{k}"), &server.url())).collect();
    let stores: Vec<Box<dyn RunStore>> = cfgs.iter().map(|c| store::open_station(c).unwrap()).collect();
    let t = Instant::now();
    let per: Vec<(Vec<f64>, Vec<i64>)> = std::thread::scope(|sc| {
        let hs: Vec<_> = stores
            .into_iter()
            .map(|s| {
                let (cfg_toml, result) = (&cfg_toml, &result);
                sc.spawn(move || {
                    let (mut lat, mut ids) = (Vec::new(), Vec::new());
                    for i in 0..per_station {
                        let t0 = Instant::now();
                        ids.push(store_run(&*s, i, cfg_toml, result));
                        s.flush().unwrap();
                        lat.push(ms(t0.elapsed()));
                    }
                    (lat, ids)
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let wall = t.elapsed();
    let mut lat: Vec<f64> = per.iter().flat_map(|p| p.0.iter().copied()).collect();
    let mut all: Vec<i64> = per.iter().flat_map(|p| p.1.iter().copied()).collect();
    all.sort();
    all.dedup();
    let fleet = store::open_history(&cfgs[0]).unwrap();
    let listed = fleet.list().unwrap();
    let of_line = listed.iter().filter(|r| r.station.starts_with("line-")).count();
    assert_eq!(all.len(), STATIONS * per_station);
    assert_eq!(of_line, STATIONS * per_station);
    println!("\n3. {STATIONS} stations at once, {per_station} runs each (4 writes, then delivered, per run):");
    println!(
        "   {:.2} s in all, {:.0} runs/s; per run on the server: median {:.1} ms, 95th {:.1} ms, max {:.1} ms",
        wall.as_secs_f64(),
        (STATIONS * per_station) as f64 / wall.as_secs_f64(),
        pct(&mut lat, 0.5),
        pct(&mut lat, 0.95),
        pct(&mut lat, 1.0)
    );
    println!("   {} runs on the server, ids unique, each with its own station's name", of_line);
    drop(ids);
}
