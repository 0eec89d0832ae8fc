//! No silent waits (issue "A station that never hangs"): a serial port that
//! is open but silent (unit unpowered, TX/RX swapped), or that sends bytes
//! with no valid frame in them (wrong baud), fails the run within
//! `control.imu_lost_timeout_s`, saying what to check. Before, a periodic
//! counter report looked like data and the run waited forever.

use std::os::fd::{FromRawFd, OwnedFd};
use std::time::{Duration, Instant};

mod station_support;

use station::config::{Config, InterfaceKind};

use station_support::{in_dir, run_job};

/// A pty pair: the master (the "unit" end, kept open) and the slave's path.
fn pty() -> (OwnedFd, std::path::PathBuf) {
    let (mut master, mut slave) = (0, 0);
    let r = unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    assert_eq!(r, 0, "openpty");
    let path = std::fs::read_link(format!("/proc/self/fd/{slave}")).unwrap();
    // Raw from the start, like a serial line, so no line discipline (canonical
    // lines, echo back to an unread master) stands between the junk and the
    // station. Without it the junk test failed once under a load of 8 with
    // "not a byte" (not reproduced in 14 runs after; this removes the one
    // pty-side wait we could find).
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(slave, &mut t), 0, "tcgetattr");
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(slave, libc::TCSANOW, &t), 0, "tcsetattr");
        libc::close(slave)
    };
    (unsafe { OwnedFd::from_raw_fd(master) }, path)
}

fn run_on(device: std::path::PathBuf, dir: &std::path::Path) -> (String, Duration) {
    let mut cfg = in_dir(Config::default(), dir);
    cfg.interface.kind = InterfaceKind::Serial;
    cfg.interface.serial.device = device;
    cfg.control.imu_lost_timeout_s = 2.0;
    let t0 = Instant::now();
    let rr = run_job(cfg, "SN-SILENT", Duration::from_secs(60));
    assert_eq!(rr.status, "failed");
    (rr.reason.unwrap_or_default(), t0.elapsed())
}

#[test]
fn a_silent_port_fails_the_run_saying_what_to_check() {
    let dir = tempfile::tempdir().unwrap();
    let (_master, path) = pty();
    let (why, took) = run_on(path, dir.path());
    assert!(why.contains("not a byte") && why.contains("powered") && why.contains("TX/RX"), "{why}");
    assert!(took < Duration::from_secs(30), "took {took:?}");
}

#[test]
fn bytes_without_a_valid_frame_point_at_the_baud_rate() {
    let dir = tempfile::tempdir().unwrap();
    let (master, path) = pty();
    // A unit at the wrong baud rate: a steady stream of bytes, never a frame.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let writer = {
        let stop = stop.clone();
        let mut f = std::fs::File::from(master);
        std::thread::spawn(move || {
            use std::io::Write;
            let junk: Vec<u8> = (0..256u32).map(|i| (i * 37 % 251) as u8).filter(|b| *b != 0xAA).collect();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if f.write_all(&junk).is_err() {
                    std::thread::sleep(Duration::from_millis(5));
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    let (why, _) = run_on(path, dir.path());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = writer.join();
    assert!(why.contains("0 valid frames") && why.contains("interface.serial.baud"), "{why}");
}
