//! Offline simulation speed at 2000 Hz, as samples per second: divide by
//! 2000 for the multiple of real time (target >= 300x on one core).
//!
//! `cargo bench -p station-drivers --bench sim`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use station_drivers::sim::timeline::TableTimeline;
use station_drivers::sim::{ImuNominal, SimConfig, SimImu, Site, TableAxis, TableGeometry, TableTimelineBuilder};
use std::hint::black_box;

/// 60 s of a lab path: dwells, a 180 deg outer turn, a 360 deg inner turn.
fn path(cfg: &SimConfig) -> TableTimeline {
    let mut b = TableTimelineBuilder::new(TableGeometry::default(), cfg);
    b.dwell(10.0);
    b.turn(TableAxis::Outer, 180.0, 20.0);
    b.dwell(10.0);
    b.turn(TableAxis::Inner, 360.0, 20.0);
    b.dwell(60.0);
    b.finish().0
}

fn bench(c: &mut Criterion) {
    let n = 120_000u64; // 60 s at 2000 Hz
    let mut g = c.benchmark_group("sim");
    g.throughput(Throughput::Elements(n));
    g.sample_size(10);
    for (name, cfg) in [
        ("default_unit_on_absorbers_60s", SimConfig::default()),
        ("with_lever_arm_60s", SimConfig { lever_arm_m: [0.05, -0.03, 0.1], ..SimConfig::default() }),
    ] {
        let tl = path(&cfg);
        g.bench_function(name, |bch| {
            bch.iter(|| {
                let mut imu = SimImu::new(&cfg, Site::new(28.22, 50.0, None), ImuNominal::default());
                let mut acc = 0i64;
                for _ in 0..n {
                    let s = imu.step(&tl);
                    acc += i64::from(s.gyro_counts[2]);
                }
                black_box(acc)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
