//! Front-end throughput: 60 s of 2000 Hz dithered samples per iteration.
//! Real-time factor = 60 s / (time per iteration).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use station::config::Config;
use station::drivers::imu::{status, Sample};
use station::engine::frontend::FrontEnd;

fn samples(n: usize) -> Vec<Sample> {
    let mut ang = [0.0f64; 3];
    let mut out = [0i64; 3];
    let mut vel = 0.0f64;
    let mut vout = 0i64;
    (0..n)
        .map(|k| {
            let t = (k + 1) as f64 / 2000.0;
            let mut g = [0i32; 3];
            for i in 0..3 {
                let f = [380.0, 420.0, 460.0][i];
                ang[i] = 0.5 + 166.0 * (2.0 * std::f64::consts::PI * f * t).sin() + 20.0 * t;
                let c = ang[i].floor() as i64;
                g[i] = (c - out[i]) as i32;
                out[i] = c;
            }
            vel += 489.5;
            let c = vel.floor() as i64;
            let a = (c - vout) as i32;
            vout = c;
            Sample {
                seq: k as u16,
                t_us: (t * 1e6) as u32,
                gyro_counts: g,
                accel_counts: [3, -2, a],
                temp_centi_c: 2500,
                status: status::NOMINAL,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let data = samples(120_000);
    let cfg = Config::default();
    let mut group = c.benchmark_group("frontend");
    group.throughput(Throughput::Elements(data.len() as u64));
    group.sample_size(20);
    group.bench_function("push_60s_2000hz", |b| {
        let mut out = Vec::with_capacity(16_000);
        // Designing the FIR (and verifying its rejection) is a one-off at start-up.
        let proto = FrontEnd::new(&cfg.engine(), None).expect("default config");
        b.iter(|| {
            let mut fe = proto.clone();
            out.clear();
            for s in &data {
                fe.push(s, &mut out);
            }
            fe.flush(&mut out);
            std::hint::black_box(out.len())
        })
    });
    group.bench_function("new_design_fir", |b| {
        b.iter(|| std::hint::black_box(FrontEnd::new(&cfg.engine(), None).expect("default config").delay_s()))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
