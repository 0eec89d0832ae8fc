//! Monte Carlo over simulator seeds, shared by the accuracy tests.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// `run(seed)` for seeds `1..=seeds` on two threads (each seed is a whole
/// simulated path, so two at a time bounds the memory); results in seed order.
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
