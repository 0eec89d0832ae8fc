//! CanAssembler and the candump parser on arbitrary input: never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use station_drivers::imu::can_frame::{CanAssembler, RxFrame};
use station_drivers::imu::capture::{parse_candump_line, CandumpLine};

fuzz_target!(|data: &[u8]| {
    let mut a = CanAssembler::new(0x180, 500.0);
    let mut n = 0u64;
    // 14-byte records: receive time (i32 x 1000), id offset, len, data.
    for r in data.chunks_exact(14) {
        let t = i64::from(i32::from_le_bytes([r[0], r[1], r[2], r[3]])) * 1000;
        let id = 0x17E + u32::from(r[4] % 8);
        let mut d = [0u8; 8];
        d.copy_from_slice(&r[6..14]);
        let f = RxFrame { rx_time_us: t, id, extended: r[4] & 0x80 != 0, len: r[5] % 9, data: d };
        a.push(&f, &mut |_| n += 1);
    }
    a.finish(&mut |_| n += 1);
    assert_eq!(a.counters().frames, n);
    if let Ok(text) = std::str::from_utf8(data) {
        for line in text.lines() {
            if let CandumpLine::Frame(f) = parse_candump_line(line) {
                assert!(f.len <= 8);
            }
        }
    }
});
