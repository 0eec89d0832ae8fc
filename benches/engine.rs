//! Engine speed: the filter's predict and zero-velocity update (alone, and
//! with the consider analysis of an applied stage-1 record), and a whole
//! pass of the engine (front-end, navigation, filter) over one hour of
//! simulated 2000 Hz samples of the default path (repeated), without and
//! with a stage-1 record. Real-time factor = 3600 s / (time per pass).
//! And `station replay` as a user runs it: the default path's capture
//! (27 min of 2000 Hz serial frames) from a file, decoded on its thread,
//! two passes: real-time factor = the capture's duration / (time per replay).

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use station::config::Config;
use station::drivers::imu::Sample;
use station::engine::filter::kalman::{Consider, Kalman};
use station::engine::filter::model::{ConsiderAccum, ConsiderVec, Cov, StateVec, TransitionAccum};
use station::engine::{Engine, Params};
use station::result::{AccelStage1Result, Misalignment};
use station::simrun::simulate;
use std::hint::black_box;

fn filter(c: &mut Criterion) {
    let p0 = StateVec::from_fn(|i, _| 1e-6 * (i + 1) as f64);
    let mut acc = TransitionAccum::default();
    let mut cacc = ConsiderAccum::default();
    let cbn = *nalgebra::Rotation3::from_euler_angles(0.1, 0.2, 0.3).matrix();
    for _ in 0..10 {
        acc.add(&cbn, &Vector3::new(1e-3, 2e-3, -1e-3), &Vector3::new(0.0, 0.0, 0.049), 0.005);
        cacc.add(&cbn, &Vector3::new(0.0, 0.0, 0.049));
    }
    let wie = Vector3::new(0.0, 6.4e-5, 3.4e-5);
    let q = StateVec::from_element(1e-12);
    c.bench_function("filter transition (accumulated, 10 increments)", |b| {
        b.iter(|| black_box(acc.transition(black_box(&wie))))
    });
    let (p11, p12) = acc.transition(&wie);
    let mut kf = Kalman::new(&p0);
    c.bench_function("filter predict (21 states, block-sparse)", |b| b.iter(|| kf.predict(&p11, &p12, &q)));
    let mut kf = Kalman::new(&p0);
    c.bench_function("filter zero-velocity update (Joseph)", |b| {
        b.iter(|| {
            kf.p = Cov::from_diagonal(&p0);
            black_box(kf.zupt(&Vector3::new(1e-4, -2e-4, 3e-5), 9e-8))
        })
    });
    // The same with the consider analysis (9 stage-1 parameters) beside.
    let (_, _, g11) = acc.transition_and_g11(&wie);
    c.bench_function("consider transition (accumulated, 10 increments)", |b| {
        b.iter(|| black_box(cacc.transition(black_box(&g11))))
    });
    let phi_c = cacc.transition(&g11);
    let var_c = ConsiderVec::from_element(1e-12);
    let mut kf = Kalman::new(&p0);
    let mut con = Consider::new(var_c);
    c.bench_function("filter predict + consider (21 states, 9 consider)", |b| {
        b.iter(|| {
            kf.predict(&p11, &p12, &q);
            con.predict(&p11, &p12, &phi_c);
        })
    });
    let mut kf = Kalman::new(&p0);
    let mut con = Consider::new(var_c);
    c.bench_function("filter zero-velocity update + consider", |b| {
        b.iter(|| {
            kf.p = Cov::from_diagonal(&p0);
            let (dx, k) = kf.zupt_with_gain(&Vector3::new(1e-4, -2e-4, 3e-5), 9e-8).unwrap();
            con.update(&k);
            black_box(dx)
        })
    });
}

/// One hour of samples: the default path three times over.
fn hour_of_samples() -> (Config, Vec<Sample>) {
    let mut cfg = Config::default();
    let steps = cfg.path.steps.clone();
    for _ in 0..2 {
        cfg.path.steps.extend(steps.iter().cloned());
    }
    let mut v = Vec::with_capacity(8_000_000);
    simulate(&cfg, &mut |s| {
        if v.len() < 7_200_000 {
            v.push(*s)
        }
    })
    .expect("simulate");
    (cfg, v)
}

fn replay(c: &mut Criterion) {
    let (cfg, samples) = hour_of_samples();
    assert!(samples.len() >= 7_200_000, "the path gave only {} samples", samples.len());
    let mut g = c.benchmark_group("replay");
    g.sample_size(10).measurement_time(Duration::from_secs(40));
    // A stage-1 record with zero corrections (the simulated unit has no
    // stage-1 errors here) and typical sigmas: the consider analysis runs.
    let record = AccelStage1Result {
        scale_factor_sigma_ppm: [0.5; 3],
        misalignment_sigma_arcsec: Misalignment::from_array([0.8; 6]),
        ..AccelStage1Result::default()
    };
    for (name, stage1) in [
        ("one pass over 1 h of 2000 Hz samples", None),
        ("one pass over 1 h, stage-1 record applied (consider)", Some(&record)),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut e = Engine::with_compensation(&cfg.engine(), stage1, Params::default(), 1, 1).unwrap();
                let mut ev = Vec::new();
                for s in &samples {
                    e.push(s, &mut ev);
                    ev.clear();
                }
                black_box(e.finish(&mut ev).unwrap())
            })
        });
    }
    g.finish();
}

/// The whole two-pass replay of the default path's capture, from a file.
fn replay_file(c: &mut Criterion) {
    use std::io::Write;
    let cfg = Config::default();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("default-path.bin");
    let mut out = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut n = 0u64;
    simulate(&cfg, &mut |s| {
        out.write_all(&station::drivers::imu::encode_sample(s)).unwrap();
        n += 1;
    })
    .expect("simulate");
    out.flush().unwrap();
    drop(out);
    let capture = station::replay::Capture::open(&path, false).unwrap();
    let mut g = c.benchmark_group("replay file");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    let name = format!("two passes over the default path's capture ({:.0} s of 2000 Hz)", n as f64 / 2000.0);
    g.bench_function(name, |b| {
        b.iter(|| black_box(station::replay::stage2(&cfg, &capture, None, 2, &mut |_, _| {}, &|| {}).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, filter, replay, replay_file);
criterion_main!(benches);
