//! The IMU thread: samples from the world, faults, pacing, back-pressure.

use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::imu::frame::encode_sample;

use super::pty::{open_pty, relink, write_all_fd, Written};
use super::scene::{lock, Knocked, Mover, World};

/// How far (wall seconds) production may fall behind its pace before it
/// re-anchors instead of catching up: the table's largest jump between two
/// polls is this times the speedup in IMU time.
const MAX_LAG_WALL_S: f64 = 0.02;

/// The fastest a simulated table axis turns per wall second, whatever the
/// speedup: the station follows a rate-mode turn by polling the wrapped
/// position (docs/icd.md section 6) every few milliseconds, as it would a
/// real table (30-100 deg/s). At 200x a 30 deg/s turn was 6000 deg/s of wall
/// time, 40-250 deg between polls: it overshot a -180-deg turn by 200 deg.
/// While an axis moves, the simulation slows to this; the data are the same.
pub(super) const MAX_TABLE_WALL_DEG_S: f64 = 2000.0;

/// The most a table axis turns between two reads of its position by the
/// host (see [`crate::sim::SimTable::unread_turn_deg`]): the world waits
/// for the read rather than let the table run on. Well under half a
/// revolution, so that a host that decides when to stop a turn from the last
/// reading overshoots by less than that too.
pub(super) const MAX_UNREAD_TURN_DEG: f64 = 60.0;

/// How long (wall) the world waits for a host's next position read before
/// it decides the host has stopped following the table and runs on.
const UNREAD_WAIT_LIMIT: Duration = Duration::from_secs(5);

/// The speedup now: `speedup`, or slower while a table axis turns fast.
fn pace_now(speedup: f64, world: &World) -> f64 {
    match &world.mover {
        Mover::Table(t) => {
            let rate = t.max_rate_deg_s();
            if rate * speedup > MAX_TABLE_WALL_DEG_S {
                (MAX_TABLE_WALL_DEG_S / rate).max(1.0).min(speedup)
            } else {
                speedup
            }
        }
        Mover::Operator(_) => speedup,
    }
}

pub(super) struct Pace {
    pub(super) speedup: f64,
    pub(super) duration_s: Option<f64>,
    pub(super) vanish_at_s: Option<f64>,
    pub(super) vanish_for_s: f64,
    pub(super) link: Option<PathBuf>,
}

pub(super) fn imu_loop(
    master: OwnedFd,
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    imu_path: Arc<Mutex<PathBuf>>,
    pace: Pace,
) {
    let mut dev = Some(master);
    let mut vanish_at = pace.vanish_at_s;
    let mut back_at: Option<Instant> = None;
    let (mut origin_wall, mut origin_imu) = (Instant::now(), 0.0);
    let mut speedup = pace.speedup;
    let mut buf = Vec::with_capacity(64 * 1024);
    let dt = lock(&world).imu.sample_interval_s();
    // Since when the world waits for the table's host to read a position.
    let mut waiting_since: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        // The device comes back.
        if back_at.is_some_and(|t| Instant::now() >= t) {
            match open_pty("mock IMU") {
                Ok((m, p)) => {
                    tracing::info!("mock IMU back on {}", p.display());
                    if let Some(l) = &pace.link {
                        if let Err(e) = relink(l, &p) {
                            tracing::warn!("{e}");
                        }
                    }
                    if let Ok(mut ip) = imu_path.lock() {
                        *ip = p;
                    }
                    dev = Some(m);
                    back_at = None;
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        let (now, done, pace_now) = {
            let w = lock(&world);
            let now = w.imu.time_s();
            (now, pace.duration_s.is_some_and(|d| now >= d), pace_now(pace.speedup, &w))
        };
        if pace_now != speedup {
            // A new pace from here on: re-anchor on the samples written so far.
            (origin_wall, origin_imu, speedup) = (Instant::now(), now, pace_now);
        }
        let target = origin_imu + origin_wall.elapsed().as_secs_f64() * speedup;
        if done {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        if now + dt > target {
            std::thread::sleep(Duration::from_secs_f64(((now + dt - target) / speedup).clamp(1e-4, 0.01)));
            continue;
        }
        // Produce up to 10 ms of wall time, and at most 0.25 s of IMU time,
        // worth of samples per lock: the table's clock runs ahead of what a
        // reader has seen by at most that (a station that waits for its data
        // to catch up with the table then waits for little).
        let per_lock = (0.01 * speedup).min(0.25);
        let mut n = (((target - now) / dt) as usize).clamp(1, ((per_lock / dt) as usize).max(1));
        // A batch ends at the end of production and where the device vanishes,
        // so that exactly the samples before those instants are written.
        for end_s in [pace.duration_s, vanish_at].into_iter().flatten() {
            if end_s > now {
                n = n.min(((end_s - now) / dt).round().max(1.0) as usize);
            }
        }
        buf.clear();
        let mut in_buf = 0u64;
        // The wire faults of a batch nobody reads never reach a reader: they are
        // taken back with the batch, so `injected` counts what a reader could see.
        let faults_before = lock(&world).faults.counts;
        let mut waiting_for_read = false;
        {
            let mut guard = lock(&world);
            let World { imu, mover, faults, knock, sent_samples, lost_while_gone, .. } = &mut *guard;
            for _ in 0..n {
                if let Mover::Table(t) = mover {
                    if t.unread_turn_deg(imu.time_s() + dt) > MAX_UNREAD_TURN_DEG {
                        waiting_for_read = true;
                        break;
                    }
                }
                let s = match mover {
                    Mover::Table(t) if knock.spans.is_empty() => imu.step(t.as_ref()),
                    Mover::Table(t) => imu.step(&Knocked { table: t.as_ref(), spans: &knock.spans }),
                    Mover::Operator(o) => imu.step(o.as_ref()),
                };
                if faults.drop_sample() {
                    continue;
                }
                if dev.is_none() {
                    *lost_while_gone += 1;
                    continue;
                }
                faults.emit_frame(&encode_sample(&s), &mut buf);
                *sent_samples += 1;
                in_buf += 1;
            }
            let t = imu.time_s();
            if let Mover::Table(table) = mover {
                table.set_time(t);
                knock.update(t);
                if !waiting_for_read {
                    waiting_since = None;
                } else if waiting_since.get_or_insert_with(Instant::now).elapsed() > UNREAD_WAIT_LIMIT {
                    tracing::debug!("the table's host has not read its position for {UNREAD_WAIT_LIMIT:?}; running on");
                    table.forget_reads();
                    waiting_since = None;
                }
            }
        }
        if let Some(m) = &dev {
            if !buf.is_empty() {
                match write_all_fd(m.as_raw_fd(), &buf, &stop) {
                    Written::All => {}
                    Written::NoReader => {
                        let mut w = lock(&world);
                        w.sent_samples -= in_buf;
                        w.unread_samples += in_buf;
                        let counts = &mut w.faults.counts;
                        counts.corrupted_frames = faults_before.corrupted_frames;
                        counts.garbage_bursts = faults_before.garbage_bursts;
                        counts.garbage_bytes = faults_before.garbage_bytes;
                    }
                    Written::Stopped => break,
                    Written::Failed => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        }
        if waiting_for_read {
            std::thread::sleep(Duration::from_micros(500));
        }
        // The device disappears (IMU time), for vanish_for_s of wall time.
        let t_imu = lock(&world).imu.time_s();
        if vanish_at.is_some_and(|v| t_imu >= v) {
            vanish_at = None;
            tracing::info!("mock IMU device vanishes for {} s", pace.vanish_for_s);
            dev = None;
            if let Some(l) = &pace.link {
                let _ = std::fs::remove_file(l);
            }
            back_at = Some(Instant::now() + Duration::from_secs_f64(pace.vanish_for_s));
        }
        // Back-pressure or a slow machine: re-anchor rather than burst. The
        // table moves with the samples, so a burst is a table jump: after a
        // 0.2-s stall at 200x, 40 s of table motion at once (2400 deg of a
        // 60 deg/s turn) between two polls of its wrapped position.
        let t_now = origin_imu + origin_wall.elapsed().as_secs_f64() * speedup;
        if t_now - t_imu > MAX_LAG_WALL_S * speedup.max(1.0) {
            origin_wall = Instant::now();
            origin_imu = t_imu;
        }
    }
}
