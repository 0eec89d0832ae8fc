//! FrameDecoder on arbitrary bytes: never panics, and chunking (sizes taken
//! from the data itself) changes nothing.
#![no_main]

use libfuzzer_sys::fuzz_target;
use station_drivers::imu::frame::FrameDecoder;

fuzz_target!(|data: &[u8]| {
    let (whole, counters) = FrameDecoder::decode_all(data);
    let mut d = FrameDecoder::new();
    let mut out = Vec::new();
    let mut rest = data;
    let mut i = 0;
    while !rest.is_empty() {
        let n = (usize::from(data[i % data.len()]) % 67 + 1).min(rest.len());
        i += 1;
        d.push(&rest[..n], &mut |s| out.push(s));
        rest = &rest[n..];
    }
    d.finish(&mut |s| out.push(s));
    assert_eq!(out, whole);
    assert_eq!(d.counters(), counters);
    assert_eq!(counters.frames, whole.len() as u64);
    assert!(counters.frames * 40 + counters.bytes_skipped <= data.len() as u64);
});
