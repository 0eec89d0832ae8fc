//! Decode throughput on a generated one-hour capture at 2000 Hz.
//!
//! One hour at 2000 Hz is 7.2 million 40-byte frames, 288 MB (the issue's
//! "144 MB" is half an hour at that rate, or an hour at 1000 Hz). Both are
//! measured. A sprinkle of faults (one bad CRC and one garbage run per
//! 10 000 frames) keeps the slow path honest.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use station_drivers::imu::frame::{encode_sample, FrameDecoder};
use station_drivers::imu::{status, Sample};

fn capture(rate_hz: u32, seconds: u32) -> Vec<u8> {
    let n = rate_hz as usize * seconds as usize;
    let mut out = Vec::with_capacity(n * 40 + n / 1000);
    let dt_us = 1_000_000 / rate_hz;
    for i in 0..n {
        let s = Sample {
            seq: i as u16,
            t_us: (i as u32).wrapping_mul(dt_us),
            gyro_counts: [(i % 977) as i32 - 488, (i % 613) as i32 - 306, (i % 409) as i32 - 204],
            accel_counts: [(i % 7) as i32, (i % 11) as i32, 981 + (i % 3) as i32],
            temp_centi_c: 2500,
            status: status::NOMINAL,
        };
        let mut f = encode_sample(&s);
        if i % 10_000 == 5_000 {
            f[17] ^= 0x20;
        }
        out.extend_from_slice(&f);
        if i % 10_000 == 7_000 {
            out.extend_from_slice(&[0x00, 0xAA, 0x13, 0xAA, 0x55, 0x01, 0x22]);
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("decode");
    group.sample_size(10);
    for (name, rate, secs) in [("1h_2000Hz", 2000, 3600), ("1h_1000Hz", 1000, 3600)] {
        let bytes = capture(rate, secs);
        group.throughput(Throughput::Bytes(bytes.len() as u64));
        group.bench_with_input(BenchmarkId::new("frame_decoder", name), &bytes, |b, bytes| {
            b.iter(|| {
                let mut d = FrameDecoder::new();
                let mut sum = 0i64;
                // Read-sized chunks, as a capture reader or a serial port gives them.
                for chunk in bytes.chunks(64 * 1024) {
                    d.push(chunk, &mut |s| sum += i64::from(s.gyro_counts[0]));
                }
                d.finish(&mut |s| sum += i64::from(s.gyro_counts[0]));
                (sum, d.counters())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
