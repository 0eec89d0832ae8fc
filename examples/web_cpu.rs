//! The daemon's CPU and memory with web pages open through a whole run:
//! `station daemon` on the default simulated station (the simulated IMU on
//! a pty and the table on loopback TCP, inside the daemon, `sim.speedup`
//! times real time, the simulated operator confirming), `[web]` on
//! loopback, N pages of the live view open in one headless Chromium (real
//! pages: the script, its server-sent event feed and plots), a run started
//! over the control socket and followed to its end. Then the same run with
//! no page, for the difference the pages make.
//!
//! ```sh
//! cargo run --release --example web_cpu                      # 5 pages, then none, speed-up 50
//! cargo run --release --example web_cpu -- --pages 5 --speedup 20 --no-baseline
//! ```
//!
//! Prints, per run: the daemon's CPU time over the run (utime + stime of
//! every thread, /proc/PID/stat) as % of one core, its RSS at the start,
//! highest and end (sampled every 0.5 s), the page connections the daemon
//! held mid-run (established TCP on the web port, /proc/net/tcp), the run's
//! wall time and outcome, and the load average (the machine may be shared).
//! Needs Chromium (`apt-get install -y chromium`). `--station PATH`
//! measures another `station` binary; `--keep` keeps the work directory.

#[path = "live_support/mod.rs"]
mod live;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use live::*;

struct Measured {
    pages: usize,
    connections: usize,
    wall_s: f64,
    cpu_s: f64,
    rss_start_kib: u64,
    rss_max_kib: u64,
    rss_end_kib: u64,
    outcome: String,
}

fn main() {
    let args = Args::from_env();
    let pages = args.num("--pages", 5.0) as usize;
    let speedup = args.num("--speedup", 50.0);
    let bin = station_binary(&args);
    let mut results = vec![measure(&bin, pages, speedup, args.flag("--keep"))];
    if !args.flag("--no-baseline") && pages > 0 {
        results.push(measure(&bin, 0, speedup, args.flag("--keep")));
    }
    println!();
    println!("station daemon, default simulated run at sim.speedup = {speedup}, {} CPUs, load {}", ncpu(), loadavg());
    println!("pages  connections  run wall s  daemon CPU s  CPU % of a core  RSS start/max/end MiB  outcome");
    for m in &results {
        println!(
            "{:>5}  {:>11}  {:>10.1}  {:>12.1}  {:>15.1}  {:>6.1}/{:.1}/{:.1}          {}",
            m.pages,
            m.connections,
            m.wall_s,
            m.cpu_s,
            100.0 * m.cpu_s / m.wall_s,
            m.rss_start_kib as f64 / 1024.0,
            m.rss_max_kib as f64 / 1024.0,
            m.rss_end_kib as f64 / 1024.0,
            m.outcome
        );
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn measure(bin: &Path, pages: usize, speedup: f64, keep: bool) -> Measured {
    let tmp = tempfile::Builder::new().prefix("web_cpu-").tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let port = free_port();
    let cfg = dir.join("station.toml");
    std::fs::write(
        &cfg,
        format!(
            "[sim]\nspeedup = {speedup}\n[capture]\ndir = \"captures\"\n[store]\ndatabase = \"station.db\"\n\
             results_dir = \"results\"\n[control]\nsocket = \"station.sock\"\n[web]\nlisten = \"127.0.0.1:{port}\"\n"
        ),
    )
    .unwrap();
    let mut daemon = start_daemon(bin, &dir, &cfg);
    let pid = daemon.pid();
    let _browser = (pages > 0).then(|| open_pages(&dir, port, pages));
    if pages > 0 {
        // Every page connected to its feed before the run begins.
        let t0 = Instant::now();
        while established(port) < pages && t0.elapsed() < Duration::from_secs(60) {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    let mut ctl = Ctl::wait_connect(&dir.join("station.sock"), Duration::from_secs(10));
    ctl.set_timeout(Some(Duration::from_secs(5)));
    let _ = ctl.call(r#"{"class":"watch"}"#);
    let (cpu0, t0, rss_start) = (cpu_s(pid), Instant::now(), rss_kib(pid));
    let run = start_run(&dir);
    eprintln!("{pages} page(s): run {run} started");
    let (mut rss_max, mut connections, mut next_sample, mut outcome) = (rss_start, 0, Instant::now(), None);
    while outcome.is_none() {
        assert!(t0.elapsed() < Duration::from_secs(1800), "the run did not end in 30 minutes");
        if Instant::now() >= next_sample {
            rss_max = rss_max.max(rss_kib(pid));
            if t0.elapsed() > Duration::from_secs(10) && connections == 0 {
                connections = established(port);
            }
            next_sample += Duration::from_millis(500);
        }
        match ctl.next() {
            Some(m) if m["class"] == "result" && m["run"] == run => {
                let status = m["status"].as_str().unwrap_or("?").to_string();
                let reason = m["reason"].as_str().map(|r| format!(" ({r})")).unwrap_or_default();
                eprintln!("{pages} page(s): run {run} {status}{reason}");
                outcome = Some(status);
            }
            _ => {}
        }
    }
    let (cpu, wall, rss_end) = (cpu_s(pid) - cpu0, t0.elapsed().as_secs_f64(), rss_kib(pid));
    rss_max = rss_max.max(rss_end);
    daemon.stop(libc::SIGTERM, Duration::from_secs(20));
    if keep {
        eprintln!("work directory kept: {}", tmp.keep().display());
    }
    Measured {
        pages,
        connections,
        wall_s: wall,
        cpu_s: cpu,
        rss_start_kib: rss_start,
        rss_max_kib: rss_max,
        rss_end_kib: rss_end,
        outcome: outcome.unwrap_or_default(),
    }
}

/// Established TCP connections whose local port is `port` (IPv4 loopback).
fn established(port: u16) -> usize {
    let text = std::fs::read_to_string("/proc/net/tcp").unwrap_or_default();
    let hex = format!(":{port:04X}");
    text.lines()
        .skip(1)
        .filter(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() > 3 && f[1].ends_with(&hex) && f[3] == "01"
        })
        .count()
}

/// Headless Chromium with `n` tabs on the page (DevTools' `/json/new`).
fn open_pages(dir: &Path, port: u16, n: usize) -> Proc {
    let chromium = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| {
            Command::new("sh").arg("-c").arg(format!("command -v {b}")).output().is_ok_and(|o| o.status.success())
        })
        .expect("Chromium is not installed: apt-get install -y chromium");
    let mut child = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-background-timer-throttling",
            "--disable-renderer-backgrounding",
            "--disable-backgrounding-occluded-windows",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
        ])
        .arg(format!("--user-data-dir={}", dir.join("chromium").display()))
        .arg("about:blank")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start chromium");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let devtools = loop {
        let l = lines.next().expect("chromium exited").expect("chromium stderr");
        if let Some(u) = l.split("DevTools listening on ws://").nth(1) {
            break u.split('/').next().unwrap().to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    for _ in 0..n {
        let mut s = std::net::TcpStream::connect(&devtools).expect("DevTools HTTP");
        let url = format!("http://127.0.0.1:{port}/");
        write!(s, "PUT /json/new?{url} HTTP/1.1\r\nHost: {devtools}\r\nConnection: close\r\n\r\n").unwrap();
        // Chromium keeps the connection open: the status line is enough.
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut reply = [0u8; 64];
        let n = s.read(&mut reply).unwrap_or(0);
        let reply = String::from_utf8_lossy(&reply[..n]);
        assert!(reply.starts_with("HTTP/1.1 200"), "DevTools refused a new tab: {reply}");
    }
    Proc { child, name: "chromium" }
}
