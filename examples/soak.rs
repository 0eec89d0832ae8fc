//! The soak: `station daemon` at real time for about an hour against the
//! simulated IMU on a pty and the simulated table on loopback TCP, both in
//! their own process (`station sim serve`, speed 1), with control clients
//! connecting to the socket, sending `{"class":"watch"}`, reading a while
//! and leaving, over and over.
//!
//! ```sh
//! nohup nice -n 5 cargo run --release --example soak -- --out /tmp/soak > /tmp/soak.log 2>&1 &
//! cargo run --release --example soak -- --runs 1 --steps 1 --clients 50   # a short one (about 8 min)
//! ```
//!
//! Runs `--runs` (2) stage-2 runs back to back on a table-only path of
//! `--steps` (5) lab steps (about 34 min each: the preset paths have
//! operator re-mounts, which a simulator in another process cannot do),
//! with `--clients` (50) watchers, each staying 2-20 s per connection.
//! Every `--every` (10) s it prints the daemon's CPU (utime + stime of all
//! its threads, % of one core, over the last interval and since the start),
//! RSS (and its anonymous part) and the load average. After each run: its
//! RSS once its final passes are done. At the end: the runs' outcomes, each
//! with its RSS range during it; the samples in the captures and the `seq`
//! gaps (lost samples), CRC errors and skipped bytes, against the samples
//! the simulator wrote while the station had the port open; RSS at the
//! start, middle and end; CPU overall, median, 95th percentile and highest
//! 10-s window; the clients' connections and messages; the load average.
//! The work directory (captures, store, logs, `soak-report.txt`)
//! is `--out DIR` (default: a temporary one, kept).

#[path = "live_support/mod.rs"]
mod live;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use live::*;
use rand::{RngExt, SeedableRng};

#[derive(Default)]
struct ClientCounts {
    connections: AtomicU64,
    messages: AtomicU64,
    bytes: AtomicU64,
    connect_errors: AtomicU64,
    /// A connection the station closed while the client was still reading.
    closed_early: AtomicU64,
}

/// One watcher: connect, watch, read for a while, leave; until `stop`.
fn client(i: usize, socket: std::path::PathBuf, stop: Arc<AtomicBool>, counts: Arc<ClientCounts>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(i as u64);
    while !stop.load(Ordering::Relaxed) {
        let mut c = match Ctl::connect(&socket) {
            Ok(c) => c,
            Err(_) => {
                counts.connect_errors.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(500));
                continue;
            }
        };
        counts.connections.fetch_add(1, Ordering::Relaxed);
        if c.send(r#"{"class":"watch"}"#).is_err() {
            counts.closed_early.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        c.set_timeout(Some(Duration::from_millis(500)));
        let stay = Duration::from_secs_f64(rng.random_range(2.0..20.0));
        let t0 = Instant::now();
        while t0.elapsed() < stay && !stop.load(Ordering::Relaxed) {
            match c.next_line() {
                Ok(Some(n)) => {
                    counts.messages.fetch_add(1, Ordering::Relaxed);
                    counts.bytes.fetch_add(n as u64, Ordering::Relaxed);
                }
                Ok(None) => {
                    counts.closed_early.fetch_add(1, Ordering::Relaxed);
                    break;
                }
                Err(_) => {} // the read timeout: nothing new yet
            }
        }
        c.shutdown();
        drop(c);
        std::thread::sleep(Duration::from_secs_f64(rng.random_range(0.1..2.0)));
    }
}

struct Sample {
    t_s: f64,
    cpu_s: f64,
    rss_kib: u64,
    rss_anon_kib: u64,
    load: String,
}

fn main() {
    let args = Args::from_env();
    let runs = args.num("--runs", 2.0) as usize;
    let steps = args.num("--steps", 5.0) as usize;
    let n_clients = args.num("--clients", 50.0) as usize;
    let rate = args.num("--rate", 2000.0);
    let every = Duration::from_secs_f64(args.num("--every", 10.0));
    let bin = station_binary(&args);
    let dir = match args.value("--out") {
        Some(d) => {
            let d = std::path::PathBuf::from(d);
            assert!(
                !d.exists() || std::fs::read_dir(&d).unwrap().next().is_none(),
                "--out {} is not empty",
                d.display()
            );
            std::fs::create_dir_all(&d).unwrap();
            d
        }
        None => tempfile::Builder::new().prefix("soak-").tempdir().unwrap().keep(),
    };
    let socket = dir.join("station.sock");
    println!("soak in {}: {runs} run(s) of {steps} step(s) at {rate} Hz, {n_clients} clients", dir.display());

    let sim = Sim::start(&bin, &dir, rate);
    let cfg = write_station_toml(&dir, &sim, rate, steps);
    let mut daemon = start_daemon(&bin, &dir, &cfg);
    let pid = daemon.pid();
    let t0 = Instant::now();
    let (rss_idle, rss_anon_idle) = (rss_kib(pid), rss_anon_kib(pid));
    let load_start = loadavg();
    println!("daemon pid {pid}, idle RSS {rss_idle} KiB (anon {rss_anon_idle}), load average {load_start}");

    // The sampler.
    let samples: Arc<Mutex<Vec<Sample>>> = Arc::default();
    let stop_sampler = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (samples, stop) = (samples.clone(), stop_sampler.clone());
        std::thread::spawn(move || {
            let cpu0 = cpu_s(pid);
            let mut last = (0.0, cpu0);
            let mut next = Instant::now() + every;
            while !stop.load(Ordering::Relaxed) {
                if Instant::now() < next {
                    std::thread::sleep(Duration::from_millis(100));
                    continue;
                }
                next += every;
                let (t, c) = (t0.elapsed().as_secs_f64(), cpu_s(pid));
                let s = Sample {
                    t_s: t,
                    cpu_s: c - cpu0,
                    rss_kib: rss_kib(pid),
                    rss_anon_kib: rss_anon_kib(pid),
                    load: loadavg(),
                };
                println!(
                    "t {:6.0} s  cpu {:6.3} % (last {:.0} s)  {:6.3} % (since start)  rss {} KiB (anon {})  load {}",
                    t,
                    100.0 * (c - last.1) / (t - last.0),
                    t - last.0,
                    100.0 * s.cpu_s / t,
                    s.rss_kib,
                    s.rss_anon_kib,
                    s.load
                );
                last = (t, c);
                samples.lock().unwrap().push(s);
            }
        })
    };

    // The watchers.
    let counts = Arc::new(ClientCounts::default());
    let stop_clients = Arc::new(AtomicBool::new(false));
    let clients: Vec<_> = (0..n_clients)
        .map(|i| {
            let (s, st, c) = (socket.clone(), stop_clients.clone(), counts.clone());
            std::thread::spawn(move || client(i, s, st, c))
        })
        .collect();

    // The runs, back to back; each one's end from its own watcher.
    let mut outcomes = Vec::new();
    let mut run_windows = Vec::new();
    let mut rss_after = Vec::new();
    for k in 0..runs {
        let mut w = Ctl::wait_connect(&socket, Duration::from_secs(10));
        w.send(r#"{"class":"watch"}"#).unwrap();
        let started = t0.elapsed().as_secs_f64();
        let id = start_run(&dir);
        println!("run {} of {runs}: run id {id} started at t {started:.0} s", k + 1);
        let result = loop {
            match w.next() {
                Some(v) if v["class"] == "result" && v["run"].as_i64() == Some(id) => break Some(v),
                Some(_) => {}
                None => break None,
            }
        };
        let ended = t0.elapsed().as_secs_f64();
        // After the final passes (the result is sent once they are done).
        let after = (rss_kib(pid), rss_anon_kib(pid));
        println!("run {}: RSS {} KiB (anon {}) after its final passes", k + 1, after.0, after.1);
        rss_after.push(after);
        run_windows.push((started, ended));
        match result {
            Some(v) => {
                println!(
                    "run {id}: {} at t {ended:.0} s{}",
                    v["status"].as_str().unwrap_or("?"),
                    v["reason"].as_str().map(|r| format!(": {r}")).unwrap_or_default()
                );
                outcomes.push((id, v["status"].as_str().unwrap_or("?").to_string(), v["reason"].clone()));
            }
            None => {
                println!("run {id}: the watcher lost the station at t {ended:.0} s");
                outcomes.push((id, "unknown (watcher lost)".into(), serde_json::Value::Null));
                break;
            }
        }
    }

    stop_clients.store(true, Ordering::Relaxed);
    for c in clients {
        let _ = c.join();
    }
    stop_sampler.store(true, Ordering::Relaxed);
    let _ = sampler.join();
    let wall = t0.elapsed().as_secs_f64();
    let cpu_total = samples.lock().unwrap().last().map_or(0.0, |s| s.cpu_s);
    let (rss_end, load_end) = (rss_kib(pid), loadavg());
    let threads_end = threads(pid);
    daemon.stop(libc::SIGTERM, Duration::from_secs(60));
    let served = sim.stop();

    // The report.
    let samples = samples.lock().unwrap();
    let mut report = String::new();
    let mut line = |s: String| {
        println!("{s}");
        report.push_str(&s);
        report.push('\n');
    };
    line(format!("== soak report ({}) ==", dir.display()));
    line(format!(
        "duration: {:.1} min wall ({runs} run(s) of {steps} table-only lab step(s), {rate} Hz, real time); {} cores",
        wall / 60.0,
        ncpu()
    ));
    for (((id, status, reason), (a, b)), (rss, anon)) in outcomes.iter().zip(&run_windows).zip(&rss_after) {
        let why = reason.as_str().map(|r| format!(" ({r})")).unwrap_or_default();
        let during = samples.iter().filter(|s| s.t_s >= *a && s.t_s <= *b);
        let (lo, hi) = during.fold((u64::MAX, 0), |(lo, hi), s| (lo.min(s.rss_kib), hi.max(s.rss_kib)));
        line(format!(
            "run {id}: {status}{why}, t {a:.0}-{b:.0} s ({:.1} min); RSS {lo}-{hi} KiB during it, {rss} KiB (anon {anon}) after its final passes",
            (b - a) / 60.0
        ));
    }
    let mut total = CaptureCheck::default();
    for p in captures(&dir) {
        let c = check_capture(&p);
        line(format!(
            "capture {}: {} frames, {} lost (seq gaps), {} CRC errors, {} bytes skipped",
            p.file_name().unwrap().to_string_lossy(),
            c.frames,
            c.lost,
            c.crc_errors,
            c.bytes_skipped
        ));
        total.frames += c.frames;
        total.lost += c.lost;
        total.crc_errors += c.crc_errors;
        total.bytes_skipped += c.bytes_skipped;
    }
    let sent = served.as_ref().and_then(|s| s["sent_samples"].as_u64()).unwrap_or(0);
    line(format!(
        "samples: {} received, {} lost (seq gaps), {} CRC errors, {} bytes skipped; the simulator wrote {sent} while the station had the port open ({} not received)",
        total.frames,
        total.lost,
        total.crc_errors,
        total.bytes_skipped,
        sent as i64 - total.frames as i64
    ));
    // RSS: once the first run is live (a minute in), the middle, the end.
    let live_from = run_windows.first().map_or(0.0, |w| w.0 + 60.0);
    let at = |t: f64| samples.iter().find(|s| s.t_s >= t).or(samples.last());
    let rss = |t: f64| at(t).map_or(0, |s| s.rss_kib);
    let (lo, hi) = samples
        .iter()
        .filter(|s| s.t_s >= live_from)
        .fold((u64::MAX, 0), |(lo, hi), s| (lo.min(s.rss_kib), hi.max(s.rss_kib)));
    line(format!(
        "RSS: {rss_idle} KiB idle before the first run; {} KiB at the start (t {live_from:.0} s), {} KiB in the middle (t {:.0} s), {rss_end} KiB at the end; {lo}-{hi} KiB from the start on",
        rss(live_from),
        rss((live_from + wall) / 2.0),
        (live_from + wall) / 2.0,
    ));
    let mut windows: Vec<f64> =
        samples.windows(2).map(|w| 100.0 * (w[1].cpu_s - w[0].cpu_s) / (w[1].t_s - w[0].t_s)).collect();
    windows.sort_by(f64::total_cmp);
    let pct = |q: f64| windows.get(((windows.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0);
    line(format!(
        "daemon CPU: {:.3} % of a core over the whole soak ({cpu_total:.1} s CPU in {wall:.0} s); {:.0}-s windows: median {:.3} %, 95th percentile {:.3} %, highest {:.3} % (the final passes over each capture)",
        100.0 * cpu_total / wall,
        every.as_secs_f64(),
        pct(0.5),
        pct(0.95),
        pct(1.0)
    ));
    let by_thread: Vec<String> =
        threads_end.iter().map(|(_, n, c, cs)| format!("{n} {c:.1} s ({cs} switches)")).collect();
    line(format!("daemon threads at the end (CPU since start): {}", by_thread.join(", ")));
    line(format!(
        "clients: {n_clients}; {} connections, {} messages ({:.1} MB), {} connect errors, {} closed by the station",
        counts.connections.load(Ordering::Relaxed),
        counts.messages.load(Ordering::Relaxed),
        counts.bytes.load(Ordering::Relaxed) as f64 / 1e6,
        counts.connect_errors.load(Ordering::Relaxed),
        counts.closed_early.load(Ordering::Relaxed)
    ));
    let mid_load = at(wall / 2.0).map_or(String::new(), |s| s.load.clone());
    line(format!(
        "load average (1 5 15 min): {load_start} at the start, {mid_load} in the middle, {load_end} at the end"
    ));
    std::fs::write(dir.join("soak-report.txt"), &report).unwrap();
}
