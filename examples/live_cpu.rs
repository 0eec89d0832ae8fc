//! CPU of the live station at real time: the simulated IMU on a pty and the
//! simulated table on loopback TCP in their own process (`station sim
//! serve`, speed 1), the station in its own (`station run` on the pty, or
//! `station daemon` + a `start` over the control socket), and the station
//! process's CPU time (utime + stime of every thread, /proc/PID/stat) over
//! a measured window, as % of one core.
//!
//! ```sh
//! cargo run --release --example live_cpu -- --seconds 60
//! cargo run --release --example live_cpu -- --seconds 60 --mode daemon --rate 2000 --warmup 10
//! ```
//!
//! Prints the CPU % of a core (and per thread, with its context switches a
//! second: the wake-ups), RSS at the start and end of the window, the load
//! average (the machine may be shared), and what reached the capture:
//! frames, `seq` gaps (lost samples), CRC errors and skipped bytes, against
//! the samples the simulator wrote while the station had the port open.
//! The run is stopped after the window (it is a measurement, not a
//! calibration). `--station PATH` measures another `station` binary;
//! `--keep` keeps the work directory.

#[path = "live_support/mod.rs"]
mod live;

use std::time::{Duration, Instant};

use live::*;

fn main() {
    let args = Args::from_env();
    let seconds = args.num("--seconds", 60.0);
    let warmup = args.num("--warmup", 10.0);
    let rate = args.num("--rate", 2000.0);
    let mode = args.value("--mode").unwrap_or("run").to_string();
    assert!(mode == "run" || mode == "daemon", "--mode run|daemon");
    let bin = station_binary(&args);
    let tmp = tempfile::Builder::new().prefix("live_cpu-").tempdir().unwrap();
    let dir = tmp.path().to_path_buf();

    let sim = Sim::start(&bin, &dir, rate);
    let cfg = write_station_toml(&dir, &sim, rate, 5);
    let mut station = match mode.as_str() {
        "run" => start_foreground(&bin, &dir, &cfg),
        _ => {
            let d = start_daemon(&bin, &dir, &cfg);
            start_run(&dir);
            d
        }
    };
    let pid = station.pid();
    // The data flows (the capture grows), then the warm-up.
    wait_for_capture(&dir, 40 * rate as u64, Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs_f64(warmup));

    let (cpu0, th0, rss0, load0, t0) = (cpu_s(pid), threads(pid), rss_kib(pid), loadavg(), Instant::now());
    let sim_cpu0 = cpu_s(sim.proc.pid());
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (cpu1, th1, rss1, load1, wall) = (cpu_s(pid), threads(pid), rss_kib(pid), loadavg(), t0.elapsed());
    let sim_cpu1 = cpu_s(sim.proc.pid());
    let w = wall.as_secs_f64();

    // Stop the run (the capture is flushed and closed), then the simulator.
    if mode == "daemon" {
        if let Ok(mut c) = Ctl::connect(&dir.join("station.sock")) {
            c.set_timeout(Some(Duration::from_secs(10)));
            let _ = c.call(r#"{"class":"abort","reason":"live_cpu: measured"}"#);
        }
        std::thread::sleep(Duration::from_secs(2));
        station.stop(libc::SIGTERM, Duration::from_secs(30));
    } else {
        station.stop(libc::SIGINT, Duration::from_secs(30));
    }
    let served = sim.stop();

    println!("live station at real time, {rate} Hz, `station {mode}`, {} cores", ncpu());
    println!(
        "station CPU: {:.3} % of a core over {w:.1} s ({:.3} s CPU), after {warmup} s of warm-up",
        100.0 * (cpu1 - cpu0) / w,
        cpu1 - cpu0
    );
    println!("per thread (CPU % of a core, context switches per second):");
    for (tid, name, c1, cs1) in &th1 {
        let (c0, cs0) = th0.iter().find(|t| t.0 == *tid).map_or((0.0, 0), |t| (t.2, t.3));
        println!("  {tid:>7} {name:<16} {:6.3} %  {:7.1} /s", 100.0 * (c1 - c0) / w, (cs1 - cs0) as f64 / w);
    }
    println!("simulator CPU (its own process): {:.3} % of a core", 100.0 * (sim_cpu1 - sim_cpu0) / w);
    println!("RSS: {rss0} KiB at the start, {rss1} KiB at the end of the window");
    println!("load average (1 5 15 min): {load0} at the start, {load1} at the end");
    let mut total = CaptureCheck::default();
    for p in captures(&dir) {
        let c = check_capture(&p);
        total.frames += c.frames;
        total.lost += c.lost;
        total.crc_errors += c.crc_errors;
        total.bytes_skipped += c.bytes_skipped;
        total.bytes += c.bytes;
    }
    println!(
        "capture: {} bytes, {} frames, {} lost (seq gaps), {} CRC errors, {} bytes skipped",
        total.bytes, total.frames, total.lost, total.crc_errors, total.bytes_skipped
    );
    if let Some(s) = served {
        let sent = s["sent_samples"].as_u64().unwrap_or(0);
        println!(
            "simulator: {sent} samples written while the station had the port open ({} not received)",
            sent.saturating_sub(total.frames)
        );
    }
    if args.flag("--keep") {
        println!("work directory kept: {}", tmp.keep().display());
    }
}
