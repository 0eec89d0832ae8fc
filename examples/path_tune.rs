//! Tuning the lab path's timing with the covariance analysis (what
//! `station path check` prints, for many variants at once):
//!
//! `cargo run --release --example path_tune -- [DWELL_S REVS_DEG N_HALF ALIGN_S]`
//!
//! prints the predicted 1-sigma of `station::path::table_path` with those
//! parameters (default: the default path's) at realistic and at low noise.
use station::config::Config;
use station::path::predict::predict_sigmas;
use station::path::table_path;

fn main() -> std::process::ExitCode {
    let args: Vec<f64> = match std::env::args().skip(1).map(|a| a.parse::<f64>()).collect() {
        Ok(v) => v,
        Err(e) => {
            eprintln!("usage: path_tune [DWELL_S REVS_DEG N_HALF ALIGN_S] (numbers): {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let arg = |i: usize, default: f64| args.get(i).copied().unwrap_or(default);
    let (dwell, revs, n_half, align) = (arg(0, 25.0), arg(1, 1620.0), arg(2, 2.0) as usize, arg(3, 60.0));
    let path = table_path(dwell, revs, n_half, align);
    for (label, arw, vrw) in [("realistic", 0.002, 10.0), ("low", 0.0003, 5.0)] {
        let mut cfg = Config { path: path.clone(), ..Config::default() };
        cfg.imu.arw_deg_rth = arw;
        cfg.imu.vrw_ug_rthz = vrw;
        let p = match predict_sigmas(&cfg) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{e}");
                return std::process::ExitCode::FAILURE;
            }
        };
        let Some(g) = p.result.gyro.as_ref() else { return std::process::ExitCode::FAILURE };
        let f = |v: &[f64], d: usize| v.iter().map(|x| format!("{x:.d$}")).collect::<Vec<_>>().join(" ");
        println!(
            "dwell {dwell} s, {revs} deg, {n_half} half turns, {label:9} {:5.0} s: bias {} deg/h, sf {} ppm, mis {} arcsec",
            p.duration_s,
            f(&g.bias_sigma_deg_h, 4),
            f(&g.scale_factor_sigma_ppm, 3),
            f(&g.misalignment_sigma_arcsec.to_array(), 3),
        );
    }
    std::process::ExitCode::SUCCESS
}
