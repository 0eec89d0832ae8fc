use super::*;
use crate::engine::frontend::{min_rejection_db, response};
use crate::engine::EngineConfig;
use crate::result::Misalignment;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const G: f64 = 9.79;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller: rand_distr is not a dev-dependency of this crate.
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A synthetic unit: true angle and velocity accumulate in pulse units and
/// leave as whole counts (nothing lost to quantisation), plus dither,
/// absorber vibration and white noise.
struct Synth {
    fs: f64,
    n: u64,
    seq: u16,
    t0_us: u32,
    ang: [f64; 3],
    ang_out: [i64; 3],
    vel: [f64; 3],
    vel_out: [i64; 3],
    dither_arcsec: f64,
    dither_hz: [f64; 3],
    vib_arcsec_rms: f64,
    arw_deg_rth: f64,
    vrw_ug_rthz: f64,
    status: u16,
    rng: ChaCha8Rng,
}

impl Synth {
    fn new(seed: u64) -> Self {
        Self {
            fs: 2000.0,
            n: 0,
            seq: 0,
            t0_us: 1_000_000,
            ang: [0.5; 3],
            ang_out: [0; 3],
            vel: [0.5; 3],
            vel_out: [0; 3],
            dither_arcsec: 150.0,
            dither_hz: [380.0, 420.0, 460.0],
            vib_arcsec_rms: 2.0,
            arw_deg_rth: 0.002,
            vrw_ug_rthz: 10.0,
            status: status::NOMINAL,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    fn quiet(seed: u64) -> Self {
        Self { dither_arcsec: 0.0, vib_arcsec_rms: 0.0, arw_deg_rth: 0.0, vrw_ug_rthz: 0.0, ..Self::new(seed) }
    }

    /// Oscillating angle (dither + vibration) of axis `i` at time `t`, arcsec.
    fn osc_arcsec(&self, i: usize, t: f64) -> f64 {
        let tau = 2.0 * std::f64::consts::PI;
        let dither = self.dither_arcsec * (tau * self.dither_hz[i] * t + i as f64).sin();
        // Two absorber modes, each sqrt(2) rms: 2 arcsec rms together.
        let a = self.vib_arcsec_rms;
        let vib = a * (tau * 13.0 * t + 0.3 * i as f64).sin() + a * (tau * 31.0 * t + 1.1 * i as f64).sin();
        dither + vib
    }

    /// One sample with body rate `w` (rad/s) and specific force `f` (m/s^2) over it.
    fn step(&mut self, w: [f64; 3], f: [f64; 3]) -> Sample {
        let dt = 1.0 / self.fs;
        let t1 = (self.n + 1) as f64 * dt;
        let t0 = self.n as f64 * dt;
        let pulse_rad = 0.9 * ARCSEC_RAD;
        let mut gyro = [0i32; 3];
        let mut accel = [0i32; 3];
        for i in 0..3 {
            let osc = (self.osc_arcsec(i, t1) - self.osc_arcsec(i, t0)) * ARCSEC_RAD;
            let arw = self.arw_deg_rth.to_radians() / 60.0 * dt.sqrt() * gauss(&mut self.rng);
            self.ang[i] += (w[i] * dt + osc + arw) / pulse_rad;
            let c = self.ang[i].floor() as i64;
            gyro[i] = (c - self.ang_out[i]) as i32;
            self.ang_out[i] = c;
            let vrw = self.vrw_ug_rthz * 1e-6 * 9.80665 * dt.sqrt() * gauss(&mut self.rng);
            self.vel[i] += (f[i] * dt + vrw) / 1e-5;
            let c = self.vel[i].floor() as i64;
            accel[i] = (c - self.vel_out[i]) as i32;
            self.vel_out[i] = c;
        }
        let s = Sample {
            seq: self.seq,
            t_us: self.t0_us.wrapping_add((t1 * 1e6).round() as u32),
            gyro_counts: gyro,
            accel_counts: accel,
            temp_centi_c: 2500,
            status: self.status,
        };
        self.n += 1;
        self.seq = self.seq.wrapping_add(1);
        s
    }

    fn t(&self) -> f64 {
        self.n as f64 / self.fs
    }
}

fn still_f() -> [f64; 3] {
    [0.0, 0.0, G]
}

fn run(fe: &mut FrontEnd, samples: &[Sample]) -> Vec<NavIncrement> {
    let mut out = Vec::new();
    for s in samples {
        fe.push(s, &mut out);
    }
    fe.flush(&mut out);
    out
}

fn default_fe() -> FrontEnd {
    FrontEnd::new(&EngineConfig::default(), None).unwrap()
}

#[test]
fn fir_taps_sum_to_one_and_reject_the_dither_band() {
    let fe = default_fe();
    let fir = fe.fir().expect("stripping is on for sim");
    assert_eq!(fir.taps.iter().sum::<i64>(), 1i64 << fir.shift, "DC gain exactly 1");
    // Every polyphase branch of the combined filter sums to one: each input
    // count leaves with total weight exactly 1.
    let d = fe.decimation();
    assert_eq!(d, 10);
    for p in 0..d {
        let s: i64 = fir.combined.iter().skip(p).step_by(d).sum();
        assert_eq!(s, 1i64 << fir.shift, "phase {p}");
    }
    let rej = min_rejection_db(&fir.taps, fir.shift, 2000.0, 300.0, 600.0);
    assert!(rej >= 80.0, "rejection over 300-600 Hz is {rej:.1} dB");
    // Flat where the motion is.
    for f in [0.0, 1.0, 5.0, 20.0] {
        let g = response(&fir.taps, fir.shift, f / 2000.0);
        assert!((g - 1.0).abs() < 1e-4, "gain at {f} Hz is {g}");
    }
    // Linear phase: symmetric taps, delay (len-1)/2.
    let n = fir.taps.len();
    assert!(n % 2 == 1);
    assert!((0..n).all(|i| fir.taps[i] == fir.taps[n - 1 - i]));
    assert_eq!(fir.delay, (n - 1) / 2);
}

#[test]
fn unreachable_fir_spec_is_refused_with_the_key() {
    let mut cfg = EngineConfig::default();
    cfg.filter.fir_stopband_hz = 1500.0;
    let err = FrontEnd::new(&cfg, None).err().expect("stopband above Nyquist").to_string();
    assert!(err.contains("fir_stopband_hz"), "{err}");
    let mut cfg = EngineConfig::default();
    cfg.filter.nav_rate_hz = 300.0;
    let err = FrontEnd::new(&cfg, None).err().expect("2000/300 is not whole").to_string();
    assert!(err.contains("nav_rate_hz"), "{err}");
}

#[test]
fn angle_and_velocity_are_conserved_over_a_long_run() {
    let mut syn = Synth::new(7);
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut samples = Vec::new();
    let mut w = [0.0; 3];
    for k in 0..400_000 {
        if k % 4000 == 0 {
            w = [rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)];
        }
        samples.push(syn.step(w, [0.3, -1.0, G]));
    }
    let out = run(&mut default_fe(), &samples);
    for i in 0..3 {
        let cin: i64 = samples.iter().map(|s| s.gyro_counts[i] as i64).sum();
        let ain = cin as f64 * 0.9 * ARCSEC_RAD;
        let aout: f64 = out.iter().map(|o| o.dtheta_rad[i]).sum();
        assert!((aout - ain).abs() <= 1e-12 * ain.abs().max(1.0), "gyro {i}: {aout} vs {ain}");
        let vin = samples.iter().map(|s| s.accel_counts[i] as i64).sum::<i64>() as f64 * 1e-5;
        let vout: f64 = out.iter().map(|o| o.dv_m_s[i]).sum();
        assert!((vout - vin).abs() <= 1e-12 * vin.abs().max(1.0), "accel {i}: {vout} vs {vin}");
    }
}

#[test]
fn all_six_channels_have_the_same_delay() {
    // A rate step at sample n0, a different rate on every channel. A
    // linear-phase FIR with unity DC gain passes a ramp delayed by exactly its
    // group delay, so once the transient is over the accumulated output at
    // t_s is exactly rate * (t_s - t_step) on every channel: the delay is
    // the same everywhere and is removed from t_s.
    let n0 = 1234usize;
    let rates = [7i32, -3, 11, 490, -20, 5];
    let samples: Vec<Sample> = (0..6000u32)
        .map(|k| {
            let on = k as usize >= n0;
            let r = |i: usize| if on { rates[i] } else { 0 };
            Sample {
                seq: k as u16,
                t_us: 500 * (k + 1),
                gyro_counts: [r(0), r(1), r(2)],
                accel_counts: [r(3), r(4), r(5)],
                status: status::NOMINAL,
                ..Sample::default()
            }
        })
        .collect();
    let mut fe = default_fe();
    let out = run(&mut fe, &samples);
    let mut sum = [0.0f64; 6];
    let mut checked = 0;
    for o in &out {
        for i in 0..3 {
            sum[i] += o.dtheta_rad[i] / (0.9 * ARCSEC_RAD);
            sum[3 + i] += o.dv_m_s[i] / 1e-5;
        }
        // Samples with index n0..=m have ended by t_s = 500us (m + 1).
        let m = (o.t_s / 500e-6).round() as i64 - 1;
        let k_in = m - n0 as i64 + 1;
        if o.t_s > 0.7 && o.t_s < 2.9 {
            checked += 1;
            for i in 0..6 {
                let want = rates[i] as f64 * k_in as f64;
                assert!((sum[i] - want).abs() < 1e-6, "channel {i} at {}: {} vs {want}", o.t_s, sum[i]);
            }
        }
    }
    assert!(checked > 400);
    assert!((fe.delay_s() - 12e-3).abs() < 5e-3, "delay {} s", fe.delay_s());
}

#[test]
fn dither_is_stripped_to_arw_level() {
    // Dither 150 arcsec at 380/420/460 Hz on a still unit, no vibration.
    let mut syn = Synth { vib_arcsec_rms: 0.0, ..Synth::new(3) };
    let samples: Vec<_> = (0..120_000).map(|_| syn.step([0.0; 3], still_f())).collect();
    let out = run(&mut default_fe(), &samples);
    let body = &out[100..out.len() - 100];
    for i in 0..3 {
        let raw_rms = (samples.iter().map(|s| (s.gyro_counts[i] as f64).powi(2)).sum::<f64>() / samples.len() as f64)
            .sqrt()
            * 0.9;
        // Angle of the stripped increments over 1 s: ARW gives 0.12 arcsec,
        // quantisation a fraction of a pulse; undamped dither would give
        // ~100 arcsec in one 5 ms increment.
        let inc_rms =
            (body.iter().map(|o| (o.dtheta_rad[i] / ARCSEC_RAD).powi(2)).sum::<f64>() / body.len() as f64).sqrt();
        assert!(raw_rms > 50.0, "raw per-sample dither {raw_rms} arcsec");
        assert!(inc_rms < 0.3, "axis {i}: stripped increment rms {inc_rms} arcsec");
    }
}

fn verdicts(out: &[NavIncrement]) -> (usize, usize) {
    (out.iter().filter(|o| o.still).count(), out.len())
}

#[test]
fn unit_on_absorbers_with_vibration_and_noise_is_still() {
    let mut syn = Synth::new(11);
    let samples: Vec<_> = (0..120_000).map(|_| syn.step([0.0; 3], still_f())).collect();
    let out = run(&mut default_fe(), &samples);
    // All but the first and last second (no look-behind / look-ahead there).
    let inner: Vec<_> = out.iter().filter(|o| o.t_s > 2.0 && o.t_s < 60.0).copied().collect();
    let (still, n) = verdicts(&inner);
    assert_eq!(still, n, "{still} of {n} still");
    // Earth rate is present in a real unit: add 15 deg/h and it is still still.
    let mut syn = Synth::new(12);
    let we = 7.292e-5;
    let samples: Vec<_> = (0..40_000).map(|_| syn.step([0.0, we * 0.88, we * 0.47], still_f())).collect();
    let out = run(&mut default_fe(), &samples);
    let inner: Vec<_> = out.iter().filter(|o| o.t_s > 2.0 && o.t_s < 19.0).copied().collect();
    assert!(inner.iter().all(|o| o.still));
}

#[test]
fn turning_or_hand_carried_unit_is_moving() {
    let mut syn = Synth::new(13);
    let w = 1.0f64.to_radians();
    let samples: Vec<_> = (0..40_000).map(|_| syn.step([0.0, 0.0, w], still_f())).collect();
    let out = run(&mut default_fe(), &samples);
    assert_eq!(verdicts(&out).0, 0, "a 1 deg/s turn about the vertical");
    // Slower tilt: 1 deg/s about x changes the specific force too.
    let mut syn = Synth::new(14);
    let mut samples = Vec::new();
    for _ in 0..40_000 {
        let a = syn.t() * w;
        samples.push(syn.step([w, 0.0, 0.0], [0.0, G * a.sin(), G * a.cos()]));
    }
    assert_eq!(verdicts(&run(&mut default_fe(), &samples)).0, 0, "a 1 deg/s tilt");
    // Carried by hand: a few deg/s of wobble and walking accelerations.
    let mut syn = Synth::new(15);
    let tau = 2.0 * std::f64::consts::PI;
    let mut samples = Vec::new();
    for _ in 0..60_000 {
        let t = syn.t();
        let wx = 2.0f64.to_radians() * (tau * 0.7 * t).sin();
        let wy = 1.5f64.to_radians() * (tau * 1.9 * t + 1.0).sin();
        let wz = 3.0f64.to_radians() * (tau * 0.3 * t + 2.0).sin();
        let f = [0.4 * (tau * 1.8 * t).sin(), 0.3 * (tau * 0.9 * t).cos(), G + 0.8 * (tau * 1.8 * t + 0.5).sin()];
        samples.push(syn.step([wx, wy, wz], f));
    }
    assert_eq!(verdicts(&run(&mut default_fe(), &samples)).0, 0, "carried by hand");
}

/// Still, then a trapezoidal turn, then still. Returns samples and the true motion interval.
fn dwell_turn_dwell(seed: u64, deg: f64, rate_deg_s: f64, acc_deg_s2: f64) -> (Vec<Sample>, f64, f64) {
    let mut syn = Synth::new(seed);
    let (t_start, dwell) = (10.0, 10.0);
    let ramp = rate_deg_s / acc_deg_s2;
    let cruise = deg / rate_deg_s - ramp;
    assert!(cruise >= 0.0);
    let t_end = t_start + 2.0 * ramp + cruise;
    let rate_at = |t: f64| -> f64 {
        let u = t - t_start;
        if u <= 0.0 || t >= t_end {
            0.0
        } else if u < ramp {
            acc_deg_s2 * u
        } else if u < ramp + cruise {
            rate_deg_s
        } else {
            acc_deg_s2 * (t_end - t)
        }
    };
    let n = ((t_end + dwell) * 2000.0) as usize;
    let samples = (0..n)
        .map(|_| {
            let t = syn.t() + 0.25e-3;
            syn.step([0.0, 0.0, rate_at(t).to_radians()], still_f())
        })
        .collect();
    (samples, t_start, t_end)
}

#[test]
fn the_first_and_last_moments_of_a_turn_are_not_still() {
    for (seed, deg, rate, acc) in [(21, 90.0, 20.0, 20.0), (22, 10.0, 1.0, 1.0), (23, 180.0, 10.0, 50.0)] {
        let (samples, t0, t1) = dwell_turn_dwell(seed, deg, rate, acc);
        let fe = default_fe();
        let t_first = samples[0].t_us as f64 * 1e-6 - 500e-6;
        let out = run(&mut { fe }, &samples);
        for o in &out {
            let (a, b) = (o.t_s - o.dt_s - t_first, o.t_s - t_first);
            // Overlaps the turn (with the FIR's smearing of a few ms): never still.
            if b > t0 - 0.02 && a < t1 + 0.02 {
                assert!(!o.still, "{deg} deg at {rate} deg/s: increment at {b:.3} s called still");
            }
            // Well inside the dwells: still.
            if (b > 2.0 && b < t0 - 1.0) || (a > t1 + 1.0 && b < t1 + 9.0) {
                assert!(o.still, "{deg} deg at {rate} deg/s: dwell increment at {b:.3} s not still");
            }
        }
    }
}

#[test]
fn gyros_off_stillness_uses_specific_force() {
    let mut syn = Synth { status: status::ACCELS_VALID, dither_arcsec: 0.0, ..Synth::quiet(5) };
    syn.vrw_ug_rthz = 10.0;
    let mut samples: Vec<_> = (0..20_000).map(|_| syn.step([0.0; 3], still_f())).collect();
    // Gyro counts are garbage with the gyros off: they must not matter.
    for s in &mut samples {
        s.gyro_counts = [12345, -999, 77];
    }
    let out = run(&mut default_fe(), &samples);
    assert!(out.iter().all(|o| !o.gyro_valid));
    assert!(out.iter().filter(|o| o.t_s > 2.0 && o.t_s < 9.0).all(|o| o.still));
}

fn constant_rate_samples(n: usize, dither: f64) -> Vec<Sample> {
    let mut syn = Synth { dither_arcsec: dither, ..Synth::quiet(1) };
    let w = 10.0f64.to_radians();
    (0..n).map(|_| syn.step([w, 0.0, 0.0], still_f())).collect()
}

#[test]
fn a_few_lost_samples_are_bridged_at_the_current_rate() {
    let full = constant_rate_samples(20_000, 0.0);
    let mut lossy = full.clone();
    lossy.drain(10_000..10_003);
    let mut fe = default_fe();
    let out = run(&mut fe, &lossy);
    let c = fe.counters();
    assert_eq!((c.lost_samples, c.bridged_samples, c.gaps), (3, 3, 0));
    assert_eq!(out.iter().map(|o| o.lost_samples).sum::<u32>(), 3);
    assert!(out.iter().all(|o| !o.gap));
    let angle = |v: &[NavIncrement]| v.iter().map(|o| o.dtheta_rad[0]).sum::<f64>() / ARCSEC_RAD;
    let full_out = run(&mut default_fe(), &full);
    // Rate 10 deg/s = 18 arcsec per sample: all but a fraction of a pulse recovered.
    let err = angle(&out) - angle(&full_out);
    assert!(err.abs() < 0.9, "bridged angle error {err} arcsec");
    assert_eq!(out.len(), full_out.len());
    // The timeline is the IMU's: the same as without the loss.
    assert!((out.last().unwrap().t_s - full_out.last().unwrap().t_s).abs() < 1e-9);
    // With dither the lost frames' dither increments are gone: the error is
    // bounded by the dither displacement (2 x 150 arcsec), not more.
    let full = constant_rate_samples(20_000, 150.0);
    let mut lossy = full.clone();
    lossy.drain(10_000..10_003);
    let err = angle(&run(&mut default_fe(), &lossy)) - angle(&run(&mut default_fe(), &full));
    assert!(err.abs() < 300.0, "{err}");
}

#[test]
fn a_long_gap_ends_the_segment_and_flags_the_next_increment() {
    let full = constant_rate_samples(20_000, 150.0);
    let mut lossy = full.clone();
    // Longer than filter.max_bridge_samples (200).
    lossy.drain(10_000..10_300);
    let mut fe = default_fe();
    let out = run(&mut fe, &lossy);
    let c = fe.counters();
    assert_eq!((c.lost_samples, c.bridged_samples, c.gaps), (300, 0, 1));
    let flagged: Vec<_> = out.iter().filter(|o| o.gap).collect();
    assert_eq!(flagged.len(), 1);
    assert_eq!(flagged[0].lost_samples, 300);
    // Everything that was received is accounted for: no angle created or lost.
    let cin: i64 = lossy.iter().map(|s| s.gyro_counts[0] as i64).sum();
    let aout: f64 = out.iter().map(|o| o.dtheta_rad[0]).sum::<f64>() / (0.9 * ARCSEC_RAD);
    assert!((aout - cin as f64).abs() < 1e-6 * cin as f64);
    // The next segment's time starts after the gap.
    let t_gap = lossy[10_000].t_us as f64 * 1e-6;
    assert!(flagged[0].t_s > t_gap - 0.05);
}

#[test]
fn a_dithered_gap_longer_than_its_bridge_can_take_restarts_the_navigation() {
    // 150 samples at 2 kHz: within filter.max_bridge_samples (200), but the
    // window with its sides spans 0.225 s, where the dither bridges report
    // sigmas too small (docs/lost-data.md). 130 samples (0.195 s) bridge.
    let full = constant_rate_samples(20_000, 150.0);
    for (missing, bridged, restarts) in [(130u64, 130u64, 0u64), (150, 0, 1)] {
        let mut lossy = full.clone();
        lossy.drain(10_000..10_000 + missing as usize);
        let mut fe = default_fe();
        let out = run(&mut fe, &lossy);
        let c = fe.counters();
        assert_eq!((c.lost_samples, c.bridged_samples, c.gaps), (missing, bridged, restarts), "{missing} lost");
        assert_eq!(out.iter().filter(|o| o.gap).count() as u64, restarts);
    }
}

#[test]
fn seq_and_clock_wraps_are_not_gaps() {
    let mut syn = Synth::quiet(2);
    syn.t0_us = u32::MAX - 3_000_000;
    syn.seq = 65_000;
    let samples: Vec<_> = (0..80_000).map(|_| syn.step([0.0; 3], still_f())).collect();
    let mut fe = default_fe();
    let out = run(&mut fe, &samples);
    let c = fe.counters();
    assert_eq!((c.lost_samples, c.gaps, c.clock_jumps), (0, 0, 0));
    // The unwrapped time advances evenly through both wraps.
    for w in out.windows(2).take(out.len() - 20) {
        assert!((w[1].t_s - w[0].t_s - 0.005).abs() < 1e-9);
    }
}

#[test]
fn output_does_not_depend_on_how_it_is_drained() {
    let mut syn = Synth::new(31);
    let samples: Vec<_> = (0..30_000).map(|_| syn.step([0.01, 0.0, 0.02], still_f())).collect();
    let all = run(&mut default_fe(), &samples);
    let mut fe = default_fe();
    let mut got = Vec::new();
    let mut buf = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut i = 0;
    while i < samples.len() {
        let k = rng.random_range(1..700).min(samples.len() - i);
        for s in &samples[i..i + k] {
            fe.push(s, &mut buf);
        }
        got.append(&mut buf);
        i += k;
    }
    fe.flush(&mut got);
    assert_eq!(got, all);
}

#[test]
fn can_input_is_summed_without_stripping() {
    // A CAN unit strips its own dither.
    let mut cfg = EngineConfig { strip_dither: false, ..Default::default() };
    cfg.imu.sample_rate_hz = 400.0;
    let mut fe = FrontEnd::new(&cfg, None).unwrap();
    assert!(fe.fir().is_none());
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let samples: Vec<Sample> = (0..400u32)
        .map(|k| Sample {
            seq: k as u16,
            t_us: 2500 * (k + 1),
            gyro_counts: [rng.random_range(-50..50), 3, -4],
            accel_counts: [1, rng.random_range(0..900), 2],
            status: status::NOMINAL,
            ..Sample::default()
        })
        .collect();
    let out = run(&mut fe, &samples);
    assert_eq!(out.len(), 200);
    for (k, o) in out.iter().enumerate() {
        let blk = &samples[2 * k..2 * k + 2];
        let gx: i32 = blk.iter().map(|s| s.gyro_counts[0]).sum();
        let ay: i32 = blk.iter().map(|s| s.accel_counts[1]).sum();
        assert_eq!(o.dtheta_rad[0], gx as f64 * (0.9 * ARCSEC_RAD));
        assert_eq!(o.dv_m_s[1], ay as f64 * 1e-5);
        assert!((o.t_s - blk[1].t_us as f64 * 1e-6).abs() < 1e-12);
    }
}

#[test]
fn stage1_accelerometer_compensation_recovers_the_true_force() {
    let s1 = AccelStage1Result {
        bias_m_s2: [2e-4, -1e-4, 3e-4],
        scale_factor_ppm: [300.0, -200.0, 100.0],
        misalignment_arcsec: Misalignment { xy: 20.0, xz: -30.0, yx: 10.0, yz: 40.0, zx: -15.0, zy: 25.0 },
        ..AccelStage1Result::default()
    };
    let a = Matrix3::identity()
        + Matrix3::from_diagonal(&Vector3::from(s1.scale_factor_ppm).scale(1e-6))
        + s1.misalignment_arcsec.to_matrix().scale(ARCSEC_RAD);
    let f_true = Vector3::new(1.2, -3.4, 8.9);
    let f_meas = Vector3::from(s1.bias_m_s2) + a * f_true;
    let mut syn = Synth::quiet(6);
    let samples: Vec<_> = (0..20_000).map(|_| syn.step([0.0; 3], f_meas.into())).collect();
    let out = run(&mut FrontEnd::new(&EngineConfig::default(), Some(&s1)).unwrap(), &samples);
    let (dv, dt) = out[200..1800].iter().fold((Vector3::zeros(), 0.0), |(v, t), o| (v + o.dv_m_s, t + o.dt_s));
    let f = dv / dt;
    assert!((f - f_true).norm() < 2e-5, "{f:?} vs {f_true:?}");
}

fn hostile_run(seed: u64, big: bool) -> (FrontEnd, Vec<NavIncrement>, i128) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut fe = default_fe();
    let mut out = Vec::new();
    let mut seq: u16 = 0;
    let mut t: u32 = 0;
    let mut sum_in = 0i128;
    for k in 0..200_000 {
        // Mostly a sane stream, with every kind of fault mixed in.
        match rng.random_range(0..100) {
            0 => seq = rng.random(),
            1 => t = rng.random(),
            2 => {} // duplicate seq
            3 => seq = seq.wrapping_add(rng.random_range(2..8)),
            _ => seq = seq.wrapping_add(1),
        }
        t = t.wrapping_add(500);
        let huge = big && k % 1000 == 0;
        let c = |rng: &mut ChaCha8Rng| if huge { rng.random::<i32>() } else { rng.random_range(-700..700) };
        let s = Sample {
            seq,
            t_us: t,
            gyro_counts: [c(&mut rng), c(&mut rng), c(&mut rng)],
            accel_counts: [c(&mut rng), c(&mut rng), c(&mut rng)],
            temp_centi_c: 0,
            status: if rng.random_range(0..100) == 0 { rng.random() } else { status::NOMINAL },
        };
        let before = fe.counters().samples;
        fe.push(&s, &mut out);
        if fe.counters().samples > before {
            sum_in += s.gyro_counts[0] as i128;
        }
    }
    fe.flush(&mut out);
    (fe, out, sum_in)
}

#[test]
fn hostile_samples_never_panic_and_received_counts_are_conserved() {
    let (fe, out, _) = hostile_run(66, true);
    let c = fe.counters();
    assert!(c.duplicates > 0 && c.gaps > 0 && c.bridged_samples > 0 && c.clock_jumps > 0, "{c:?}");
    assert!(out.iter().all(|o| o.t_s.is_finite() && o.dt_s.is_finite() && o.dtheta_rad.iter().all(|v| v.is_finite())));
    assert!(c.invalid_samples > 0 && c.implausible_samples > 0, "{c:?}");
    // Without extreme counts: every received count comes out; a bridged
    // sample adds at most what the plausibility limit lets a sample carry
    // (1000 deg/s at 2 kHz: 2000 pulses of 0.9 arcsec).
    let (fe, out, sum_in) = hostile_run(67, false);
    let bridged = fe.counters().bridged_samples as f64 * 2000.0;
    let sum_out: f64 = out.iter().map(|o| o.dtheta_rad[0]).sum::<f64>() / (0.9 * ARCSEC_RAD);
    assert!(fe.counters().bridged_samples > 100);
    assert!((sum_out - sum_in as f64).abs() <= bridged, "{sum_out} vs {sum_in}, bridged bound {bridged}");
}
