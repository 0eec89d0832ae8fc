//! Live SocketCAN test: needs a kernel with vcan and an interface up:
//!   sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
//!   cargo test --release -p station-drivers --features vcan-tests --test can_vcan
//! (STATION_VCAN names another interface.) Off by default: these CI kernels have no AF_CAN.
#![cfg(feature = "vcan-tests")]

use socketcan::{EmbeddedFrame, Socket, StandardId};
use station_drivers::imu::can::{carries_time, encode_can_sample, CanSource, SocketCanTransport};
use station_drivers::imu::{status, Sample};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_through_a_live_vcan_interface() {
    let iface = std::env::var("STATION_VCAN").unwrap_or_else(|_| "vcan0".into());
    let transport = SocketCanTransport::open(&iface).expect("vcan interface up (see the file header)");
    let (tx, mut rx) = mpsc::channel(4096);
    let cancel = CancellationToken::new();
    let task = tokio::spawn(CanSource::new(iface.clone(), 0x180, 500.0).run_transport(transport, tx, cancel.clone()));
    let n = 1000u64;
    let want: Vec<Sample> = (0..n)
        .map(|k| Sample {
            seq: k as u16,
            t_us: k as u32 * 2000,
            gyro_counts: [k as i32, -1, 2],
            accel_counts: [3, 4, 5],
            temp_centi_c: 1234,
            status: status::NOMINAL,
        })
        .collect();
    let sender = std::thread::spawn({
        let want = want.clone();
        move || {
            let sock = socketcan::CanSocket::open(&iface).unwrap();
            for s in &want {
                for (id, data) in encode_can_sample(s, 0x180, carries_time(u64::from(s.seq))).unwrap().frames() {
                    let f = socketcan::CanFrame::new(StandardId::new(*id).unwrap(), data).unwrap();
                    sock.write_frame_insist(&f).unwrap();
                }
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
        }
    });
    let mut got = Vec::new();
    while got.len() < n as usize {
        let s = tokio::time::timeout(std::time::Duration::from_secs(10), rx.recv()).await.unwrap().unwrap();
        got.push(s);
    }
    sender.join().unwrap();
    cancel.cancel();
    let counters = task.await.unwrap().unwrap().can.unwrap();
    assert_eq!(counters.frames, n);
    assert_eq!(got.iter().map(|s| s.gyro_counts[0]).collect::<Vec<_>>(), (0..n as i32).collect::<Vec<_>>());
}

/// Frames read a while after they arrived keep their arrival times (the
/// kernel's SO_TIMESTAMPNS), not the time they were read: the assembler's
/// gap-versus-wrap decision sees the bus's spacing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn receive_times_are_the_kernels_not_the_readers() {
    use station_drivers::imu::can::CanTransport;
    let iface = std::env::var("STATION_VCAN").unwrap_or_else(|_| "vcan0".into());
    let mut transport = SocketCanTransport::open(&iface).expect("vcan interface up (see the file header)");
    let now_us = || std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros() as i64;
    let sock = socketcan::CanSocket::open(&iface).unwrap();
    let sent_from = now_us();
    let n = 20u64;
    for k in 0..n {
        let s = Sample { seq: k as u16, t_us: k as u32 * 2000, ..Sample::default() };
        for (id, data) in encode_can_sample(&s, 0x180, carries_time(k)).unwrap().frames() {
            let f = socketcan::CanFrame::new(StandardId::new(*id).unwrap(), data).unwrap();
            sock.write_frame_insist(&f).unwrap();
        }
    }
    let sent_until = now_us();
    // The reader is held up well beyond the sending.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let read_from = now_us();
    let mut times = Vec::new();
    for _ in 0..3 * n {
        let f =
            tokio::time::timeout(std::time::Duration::from_secs(5), transport.recv()).await.unwrap().unwrap().unwrap();
        times.push(f.rx_time_us);
    }
    assert_eq!(transport.untimed_frames(), 0, "every frame has a kernel time");
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "in arrival order: {times:?}");
    for t in &times {
        assert!(
            *t >= sent_from - 1000 && *t <= sent_until + 1000,
            "arrival {t} outside the sending [{sent_from}, {sent_until}]"
        );
        assert!(*t < read_from, "arrival {t} is not the read time (from {read_from})");
    }
}
