//! The error series of a navigation and its figures (drift, CEP, velocity
//! error).

use serde::{Deserialize, Serialize};

use super::nav::FreeInertial;

/// Metres in one nautical mile.
pub const NMI_M: f64 = 1852.0;
/// One point of the error series: time since the alignment, position error
/// (east, north, radial) and horizontal velocity error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorPoint {
    pub t_s: f64,
    pub east_m: f64,
    pub north_m: f64,
    pub radial_m: f64,
    pub v_east_m_s: f64,
    pub v_north_m_s: f64,
}

impl ErrorPoint {
    pub fn of(nav: &FreeInertial, latitude0_rad: f64, t_s: f64) -> Self {
        let (e, n) = nav.position_error_en_m(latitude0_rad);
        Self {
            t_s,
            east_m: e,
            north_m: n,
            radial_m: e.hypot(n),
            v_east_m_s: nav.v_n_m_s[0],
            v_north_m_s: nav.v_n_m_s[1],
        }
    }
}

/// The figures of one error series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub duration_s: f64,
    pub drift_nmi_h: f64,
    pub cep_m: f64,
    pub final_radial_error_m: f64,
    pub max_radial_error_m: f64,
    pub velocity_error_rms_m_s: f64,
    pub velocity_error_max_m_s: f64,
}

/// `None` for an empty series.
pub fn metrics(series: &[ErrorPoint]) -> Option<Metrics> {
    let last = series.last()?;
    let (mut srt, mut stt, mut v2, mut vmax, mut rmax) = (0.0, 0.0, 0.0, 0.0f64, 0.0f64);
    for p in series {
        srt += p.radial_m * p.t_s;
        stt += p.t_s * p.t_s;
        let v = p.v_east_m_s.hypot(p.v_north_m_s);
        v2 += v * v;
        vmax = vmax.max(v);
        rmax = rmax.max(p.radial_m);
    }
    let radial: Vec<f64> = series.iter().map(|p| p.radial_m).collect();
    Some(Metrics {
        duration_s: last.t_s,
        drift_nmi_h: if stt > 0.0 { srt / stt * 3600.0 / NMI_M } else { f64::NAN },
        cep_m: quantile(&radial, 0.5),
        final_radial_error_m: last.radial_m,
        max_radial_error_m: rmax,
        velocity_error_rms_m_s: (v2 / series.len() as f64).sqrt(),
        velocity_error_max_m_s: vmax,
    })
}

/// The `q` quantile of `v` (sorted copy, linear between order statistics).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    if i + 1 < s.len() {
        s[i] * (1.0 - f) + s[i + 1] * f
    } else {
        s[i]
    }
}
