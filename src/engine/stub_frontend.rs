//! Stand-in for the front-end (src/engine/frontend/, another engineer's):
//! boxcar decimation with nominal weights and a crude rate threshold for
//! stillness. Replaced when the real front-end lands.

use nalgebra::Vector3;
use station_drivers::imu::Sample;

use super::nav::Inc;
use super::units::ARCSEC;
use super::EngineError;
use crate::config::Config;
use crate::result::AccelStage1Result;

pub struct FrontEnd {
    n: u32,
    k: u32,
    gyro_w: Vector3<f64>,
    accel_w: Vector3<f64>,
    dth: Vector3<f64>,
    dv: Vector3<f64>,
    dt_s: f64,
    last_seq: Option<u16>,
    last_t_us: Option<u32>,
    t_s: f64,
    lost: u32,
}

impl FrontEnd {
    pub fn new(cfg: &Config, _stage1: Option<&AccelStage1Result>) -> Result<Self, EngineError> {
        let n = (cfg.imu.sample_rate_hz / cfg.filter.nav_rate_hz).round().max(1.0) as u32;
        Ok(Self {
            n,
            k: 0,
            gyro_w: Vector3::from(cfg.imu.gyro_pulse_arcsec) * ARCSEC,
            accel_w: Vector3::from(cfg.imu.accel_pulse_m_s),
            dth: Vector3::zeros(),
            dv: Vector3::zeros(),
            dt_s: 0.0,
            last_seq: None,
            last_t_us: None,
            t_s: 0.0,
            lost: 0,
        })
    }

    pub fn push(&mut self, s: &Sample, out: &mut Vec<Inc>) {
        let dt = match self.last_t_us {
            Some(t) => s.t_us.wrapping_sub(t) as f64 * 1e-6,
            None => 0.0,
        };
        if let Some(q) = self.last_seq {
            self.lost += (s.seq.wrapping_sub(q).wrapping_sub(1)) as u32;
        }
        self.last_seq = Some(s.seq);
        self.last_t_us = Some(s.t_us);
        self.t_s += dt;
        if dt == 0.0 {
            return;
        }
        let g = Vector3::new(s.gyro_counts[0] as f64, s.gyro_counts[1] as f64, s.gyro_counts[2] as f64);
        let a = Vector3::new(s.accel_counts[0] as f64, s.accel_counts[1] as f64, s.accel_counts[2] as f64);
        self.dth += g.component_mul(&self.gyro_w);
        self.dv += a.component_mul(&self.accel_w);
        self.dt_s += dt;
        self.k += 1;
        if self.k >= self.n {
            let rate = self.dth.norm() / self.dt_s;
            out.push(Inc {
                t_s: self.t_s,
                dt_s: self.dt_s,
                dtheta_rad: self.dth,
                dv_m_s: self.dv,
                still: rate < 0.2f64.to_radians(),
                lost_samples: std::mem::take(&mut self.lost),
                gap: false,
                gyro_valid: true,
            });
            self.dth = Vector3::zeros();
            self.dv = Vector3::zeros();
            self.dt_s = 0.0;
            self.k = 0;
        }
    }

    pub fn flush(&mut self, _out: &mut Vec<Inc>) {}
}
