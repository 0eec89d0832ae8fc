//! The engine's filter on the error-free motion of the default path with the
//! paper's Table 1 errors injected: with no noise, two passes must recover
//! every parameter far inside the paper's accuracy (this isolates the
//! navigation and filter from the front-end and the simulator).

use nalgebra::{Matrix3, Vector3};
use station::config::Config;
use station::engine::filter::model::{Params, MIS_PAIRS};
use station::engine::nav::NavCore;
use station::engine::units::{ARCSEC, DEG_H, PPM};
use station::path::predict::ideal_increments;

fn truth() -> Params {
    let mis = [-57.58, 112.83, -21.66, 25.26, -13.88, 141.09].map(|a: f64| a * ARCSEC);
    Params {
        nabla_m_s2: Vector3::new(1e-4, 1e-4, 1e-4),
        eps_rad_s: Vector3::new(0.05, 0.05, 0.05) * DEG_H,
        dk: Vector3::new(100.0, 50.0, 100.0) * PPM,
        mis,
        ..Params::default()
    }
}

fn pass(cfg: &Config, comp: Params, p: &Params) -> Params {
    let k = Matrix3::identity() + p.gyro_matrix();
    let mut nav = NavCore::new(&cfg.engine(), comp);
    let mut ev = Vec::new();
    ideal_increments(cfg, &mut |inc| {
        let mut m = *inc;
        m.dtheta_rad = k * inc.dtheta_rad + p.eps_rad_s * inc.dt_s;
        m.dv_m_s = inc.dv_m_s + p.nabla_m_s2 * inc.dt_s;
        nav.push(&m, &mut ev);
        ev.clear();
    });
    nav.finish();
    nav.comp
}

#[test]
fn noise_free_default_path_recovers_table_1() {
    let mut cfg = Config::default();
    // Noise-free data; keep small noise in the filter so that it stays well-conditioned.
    cfg.imu.arw_deg_rth = 1e-5;
    cfg.imu.vrw_ug_rthz = 0.1;
    cfg.filter.zupt_sigma_m_s = 1e-5;
    let p = truth();
    let p1 = pass(&cfg, Params::default(), &p);
    let p2 = pass(&cfg, p1, &p);
    for (name, est) in [("pass 1", p1), ("pass 2", p2)] {
        eprintln!("{name}: eps {:?} deg/h", ((est.eps_rad_s - p.eps_rad_s) / DEG_H).as_slice());
        eprintln!("{name}: dk {:?} ppm", ((est.dk - p.dk) / PPM).as_slice());
        eprintln!("{name}: mis {:?} arcsec", (0..6).map(|k| (est.mis[k] - p.mis[k]) / ARCSEC).collect::<Vec<_>>());
        eprintln!("{name}: nabla {:?} m/s^2", (est.nabla_m_s2 - p.nabla_m_s2).as_slice());
    }
    let e = p2;
    // Bounds 100x below the low-noise goal (a third of the paper's accuracy).
    for i in 0..3 {
        assert!(((e.eps_rad_s[i] - p.eps_rad_s[i]) / DEG_H).abs() < 5e-6, "eps {i}");
        assert!(((e.dk[i] - p.dk[i]) / PPM).abs() < 2e-3, "dk {i}");
        assert!((e.nabla_m_s2[i] - p.nabla_m_s2[i]).abs() < 7e-8, "nabla {i}");
    }
    for (k, (r, c)) in MIS_PAIRS.iter().enumerate() {
        assert!(((e.mis[k] - p.mis[k]) / ARCSEC).abs() < 7e-3, "M {r}{c}");
    }
}
