//! Monte Carlo over simulator seeds, shared by the accuracy tests.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use station::config::Config;

/// The realistic case of the accuracy tests: the simulator's defaults (the
/// paper's Table 1 errors, navigation-grade noise, dither, absorbers), said
/// explicitly, and the engine told the true noise.
#[allow(dead_code)] // a helper module: not every test binary uses every helper
pub fn realistic(seed: u64) -> Config {
    let mut cfg = Config::default();
    cfg.sim.seed = seed;
    cfg.sim.gyro.arw_deg_rth = 0.002;
    cfg.sim.accel.vrw_ug_rthz = 10.0;
    cfg.sim.dither.amplitude_arcsec = [150.0; 3];
    cfg.sim.dither.frequency_hz = [380.0, 420.0, 460.0];
    cfg.sim.absorber.deflection_arcsec_per_g = 60.0;
    cfg.sim.absorber.vibration_rms_arcsec = 2.0;
    cfg.imu.arw_deg_rth = 0.002;
    cfg.imu.vrw_ug_rthz = 10.0;
    cfg
}

/// `run(seed)` for seeds `1..=seeds` on two threads (each seed is a whole
/// simulated path, so two at a time bounds the memory); results in seed order.
#[allow(dead_code)] // a helper module: not every test binary uses every helper
pub fn over_seeds<T: Send>(seeds: u64, run: impl Fn(u64) -> T + Sync) -> Vec<T> {
    let next = AtomicU64::new(1);
    let out = Mutex::new(Vec::new());
    std::thread::scope(|sc| {
        for _ in 0..2 {
            sc.spawn(|| loop {
                let seed = next.fetch_add(1, Ordering::SeqCst);
                if seed > seeds {
                    break;
                }
                let r = run(seed);
                out.lock().unwrap().push((seed, r));
            });
        }
    });
    let mut v = out.into_inner().unwrap();
    v.sort_by_key(|r| r.0);
    v.into_iter().map(|r| r.1).collect()
}
