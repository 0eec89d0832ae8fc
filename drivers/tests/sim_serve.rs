//! The mock devices end to end: the IMU pty read like a serial port, the
//! table over loopback TCP, injected faults counted as injected.
#![allow(clippy::field_reassign_with_default)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

use station_drivers::imu::frame::FrameDecoder;
use station_drivers::imu::Sample;
use station_drivers::sim::{ImuNominal, ServeConfig, SimConfig, SimServer, Site, TableGeometry};

fn serve_cfg(sim: SimConfig) -> ServeConfig {
    ServeConfig {
        sim,
        site: Site::new(28.22, 50.0, None),
        nominal: ImuNominal::default(),
        geometry: TableGeometry::default(),
        operator: false,
        table_address: Some("127.0.0.1:0".into()),
        table_pty: true,
        imu_link: None,
        duration_s: None,
    }
}

/// Read the IMU device until `n` samples decoded (or a deadline).
fn read_samples(path: &Path, n: usize, dec: &mut FrameDecoder, out: &mut Vec<Sample>) {
    let mut f = std::fs::File::open(path).unwrap();
    let mut buf = [0u8; 8192];
    let deadline = Instant::now() + Duration::from_secs(60);
    while out.len() < n && Instant::now() < deadline {
        match f.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => dec.push(&buf[..k], &mut |s| out.push(s)),
            Err(_) => break,
        }
    }
}

#[test]
fn every_frame_arrives_and_injected_faults_are_counted() {
    let mut sim = SimConfig::default();
    sim.speedup = 10.0;
    sim.faults.drop_probability = 0.002;
    sim.faults.corrupt_probability = 0.003;
    sim.faults.garbage_bursts_per_min = 120.0;
    sim.faults.garbage_burst_bytes = 57;
    let mut cfg = serve_cfg(sim);
    // Stop producing at a known point so every sent byte can be read.
    cfg.duration_s = Some(3.0);
    let server = SimServer::start(cfg).unwrap();
    let mut dec = FrameDecoder::new();
    let mut got = Vec::new();
    let path = server.imu_path();
    let reader = std::thread::spawn(move || {
        read_samples(&path, usize::MAX, &mut dec, &mut got);
        (dec, got)
    });
    // Wait for the end of production, then for the reader to drain.
    let t0 = Instant::now();
    while server.stats().imu_time_us < 3_000_000 && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    let stats = server.stats();
    server.shutdown(); // closes the pty: the reader sees the end
    let (dec, got) = reader.join().unwrap();
    let c = dec.counters();
    let inj = stats.injected;
    assert!(inj.dropped_samples > 0 && inj.corrupted_frames > 0 && inj.garbage_bursts > 0, "{inj:?}");
    assert_eq!(stats.sent_samples + stats.unread_samples, 6000 - inj.dropped_samples);
    // Every frame that was sent intact is seen; each corrupted one is one CRC error.
    assert_eq!(c.frames, stats.sent_samples - inj.corrupted_frames, "{c:?} {inj:?}");
    assert_eq!(got.len() as u64, c.frames);
    assert_eq!(c.crc_errors, inj.corrupted_frames, "{c:?}");
    assert_eq!(c.len_errors, 0);
    assert!(c.bytes_skipped >= inj.garbage_bytes, "{c:?}");
    // Every seq not received was dropped, corrupted, or produced before the
    // reader had the pty open (unread): a seq gap between good frames, or an edge.
    let lost = c.lost_samples + u64::from(got[0].seq) + (5999 - u64::from(got.last().unwrap().seq));
    assert_eq!(lost, inj.dropped_samples + inj.corrupted_frames + stats.unread_samples);
    // The IMU clock is in the frames: 500 us per seq step.
    for w in got.windows(2) {
        let steps = u32::from(w[1].seq.wrapping_sub(w[0].seq));
        assert_eq!(w[1].t_us.wrapping_sub(w[0].t_us), 500 * steps);
    }
}

fn send(rd: &mut BufReader<TcpStream>, w: &mut TcpStream, cmd: &str) -> String {
    w.write_all(format!("{cmd}\r\n").as_bytes()).unwrap();
    let mut line = String::new();
    rd.read_line(&mut line).unwrap();
    assert!(line.ends_with("\r\n"), "{line:?}");
    line.trim_end().to_string()
}

#[test]
fn the_imu_follows_the_table_commanded_over_tcp() {
    let mut sim = SimConfig::default();
    sim.speedup = 10.0;
    sim.rigid_mount = true;
    let server = SimServer::start(serve_cfg(sim)).unwrap();
    let path = server.imu_path();
    let reader = std::thread::spawn(move || {
        let mut dec = FrameDecoder::new();
        let mut got = Vec::new();
        // 12 s of IMU time: the move below takes about 6.5 s.
        read_samples(&path, 24_000, &mut dec, &mut got);
        got
    });
    // Command the move once the IMU is being read.
    while server.stats().sent_samples == 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let stream = TcpStream::connect(server.table_addr().unwrap()).unwrap();
    let mut w = stream.try_clone().unwrap();
    let mut rd = BufReader::new(stream);
    assert!(send(&mut rd, &mut w, "*IDN?").starts_with("OK Station-Sim"));
    assert_eq!(send(&mut rd, &mut w, ":INTERLOCK:CLOSE 2"), "OK");
    assert_eq!(send(&mut rd, &mut w, ":MODE:POS 2"), "OK");
    assert_eq!(send(&mut rd, &mut w, ":LIM:RATE POS,2,20"), "OK");
    assert_eq!(send(&mut rd, &mut w, ":LIM:ACC POS,2,10"), "OK");
    assert_eq!(send(&mut rd, &mut w, ":DEM:POS 2,90"), "OK");
    let t0 = Instant::now();
    loop {
        let st: u32 = send(&mut rd, &mut w, ":STAT? 2")[3..].parse().unwrap();
        if st & 0b110 == 0b110 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "move never completed");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(send(&mut rd, &mut w, ":READ:POS? 2"), "OK 90.000000");
    // The same table on its pty.
    let tp = server.table_pty_path().unwrap();
    let mut f = std::fs::OpenOptions::new().read(true).write(true).open(&tp).unwrap();
    f.write_all(b":READ:POS? 2\r\n").unwrap();
    let mut reply = String::new();
    BufReader::new(f).read_line(&mut reply).unwrap();
    assert_eq!(reply, "OK 90.000000\r\n");

    let mut got = reader.join().unwrap();
    server.shutdown();
    assert!(got.len() >= 24_000);
    // Exactly 12 s: whole periods of every dither frequency.
    got.truncate(24_000);
    assert!(got.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1)));
    // Body z is up and the outer axis turned +90 deg: the z gyro counted
    // 90 deg (x (1 + 100 ppm)) plus bias and Earth rate over the window.
    let z: i64 = got.iter().map(|s| i64::from(s.gyro_counts[2])).sum();
    let want = 90.0 * 3600.0 / 0.9;
    assert!((z as f64 - want).abs() < 0.001 * want, "{z} vs {want}");
}

#[test]
fn the_device_vanishes_and_comes_back_at_the_same_link() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("imu0");
    let mut sim = SimConfig::default();
    sim.speedup = 10.0;
    sim.faults.vanish_at_s = Some(1.0);
    sim.faults.vanish_for_s = 0.5;
    let mut cfg = serve_cfg(sim);
    cfg.imu_link = Some(link.clone());
    cfg.table_address = None;
    let server = SimServer::start(cfg).unwrap();
    let first_pty = server.imu_pty_path();
    let mut dec = FrameDecoder::new();
    let mut got = Vec::new();
    read_samples(&link, usize::MAX, &mut dec, &mut got); // ends when the device goes
    let before = got.len();
    assert!(before > 1000 && before <= 2000, "{before}");
    let t0 = Instant::now();
    while !link.exists() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    read_samples(&link, before + 4000, &mut dec, &mut got);
    assert!(got.len() >= before + 4000);
    assert_ne!(server.imu_pty_path(), Path::new(""));
    let stats = server.stats();
    server.shutdown();
    let gap = u64::from(got[before].seq.wrapping_sub(got[before - 1].seq)) - 1;
    assert!(stats.lost_while_gone > 0);
    // What was produced while gone, plus what sat unread in the old pty.
    assert!(gap >= stats.lost_while_gone, "gap {gap}, lost {}", stats.lost_while_gone);
    let _ = first_pty;
}

#[test]
fn operator_mode_turns_the_unit_on_request() {
    let mut sim = SimConfig::default();
    sim.speedup = 20.0;
    sim.operator.angle_error_deg = 0.0;
    let mut cfg = serve_cfg(sim);
    cfg.operator = true;
    cfg.table_address = None;
    cfg.table_pty = false;
    let server = SimServer::start(cfg).unwrap();
    assert!(server.table_command("*IDN?").is_err());
    let path = server.imu_path();
    let reader = std::thread::spawn(move || {
        let mut dec = FrameDecoder::new();
        let mut got = Vec::new();
        read_samples(&path, 40_000, &mut dec, &mut got);
        got
    });
    while server.stats().sent_samples == 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    // A hand turn of 180 deg at about 30 deg/s, done within the 20 s read.
    let t_done = server.operator_turn(180.0, 30.0).unwrap();
    let t_start = server.stats().imu_time_us as f64 * 1e-6;
    assert!(t_done - t_start < 15.0, "{t_done}");
    let mut got = reader.join().unwrap();
    server.shutdown();
    got.truncate(40_000);
    // Face +z up on the leveled base: the z gyro counts the turn (x (1 + 100 ppm)),
    // plus vertical Earth rate; the wobble tilts return to level.
    let z: i64 = got.iter().map(|s| i64::from(s.gyro_counts[2])).sum();
    let want = 180.0 * 3600.0 / 0.9;
    assert!((z as f64 - want).abs() < 0.001 * want, "{z} vs {want}");
}
