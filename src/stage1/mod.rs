//! Stage 1: accelerometer multi-position calibration on the precise table.
//!
//! The unit is bolted rigidly to the table with the gyros off. At each
//! position the table reports its attitude; the accelerometer output is
//! averaged over the still part of the dwell (stillness from the data: the
//! front-end's detector, which with the gyros invalid judges by the
//! specific force alone); the 12 parameters come from a weighted least-squares
//! fit against local gravity (see [`estimator`]).
//!
//! Bad positions: a dwell that was disturbed (not still long enough, or
//! scattering far more than the accelerometer noise) or whose residual is
//! an outlier is not used. If the same pose was measured again (the live
//! executor re-measures a disturbed position; the recording then holds both
//! dwells) the good measurement stands in; otherwise stage 1 is refused with
//! the positions named.
//!
//! Pure and synchronous like the engine: samples in, a result out.

pub mod config;
pub mod estimator;
pub mod store;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use station_drivers::imu::{status, Sample};
use station_drivers::sim::StillDwell;

pub use config::{default_positions, position_label, Stage1Config, Stage1PositionSpec};
pub use estimator::{FitError, Measurement, PositionReport};

use crate::config::{Config, SiteConfig, TableConfig};
use crate::engine::frontend::{FrontEnd, FrontEndError, NavIncrement};
use crate::path::BodyAxis;
use crate::result::{AccelStage1Result, CalibrationResult, UnitIdent};

/// One measured position as the station records it (the table-reported
/// attitude and when the unit was there). Recordings carry these in their
/// sidecar under `stage1_positions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage1Position {
    pub label: String,
    /// IMU time (s, unwrapped `t_us`) when the table reported in position.
    pub t_start_s: f64,
    /// IMU time when the table was commanded away.
    pub t_end_s: f64,
    /// Table-reported `C_b^n`, row-major.
    pub c_b_n: [[f64; 3]; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outer_deg: Option<f64>,
}

impl Stage1Position {
    pub fn c_b_n(&self) -> Matrix3<f64> {
        let r = &self.c_b_n;
        Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2])
    }

    /// The body direction that points up.
    pub fn up_body(&self) -> Vector3<f64> {
        let c = self.c_b_n();
        Vector3::new(c[(2, 0)], c[(2, 1)], c[(2, 2)])
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Stage1Error {
    #[error(transparent)]
    FrontEnd(#[from] FrontEndError),
    #[error(
        "stage 1 has no positions: the recording carries no table-reported attitudes (sidecar `stage1_positions`)"
    )]
    NoPositions,
    #[error("stage-1 position {label}: {reason}")]
    Position { label: String, reason: String },
    #[error("stage 1 refused: {}\nre-measure these positions (check the fixture bolts and the table), then run stage 1 again", .0.iter().map(|(l, r)| format!("{l}: {r}")).collect::<Vec<_>>().join("; "))]
    BadPositions(Vec<(String, String)>),
    #[error("stage 1: {0}")]
    Fit(#[from] FitError),
    #[error("stage 1 on the simulator: {0}")]
    Sim(String),
}

/// WGS-84 normal gravity (docs/icd.md section 4) unless the site gives a measured one.
pub fn site_gravity_m_s2(site: &SiteConfig) -> f64 {
    crate::engine::earth::Earth::new(site).gravity_m_s2
}

/// `C_0` of a mount: body to navigation at both table angles zero.
/// `up = None` is the table's own mount (`table.inner_axis_body`,
/// `table.up_body_at_zero`); a re-mount with face `up` up keeps the table's
/// inner axis direction if it is far from `up`, else takes the next body
/// axis after `up` (cyclically) as the inner axis. Same rule as the simulator.
pub fn mount_c0(table: &TableConfig, up: Option<BodyAxis>) -> Matrix3<f64> {
    let g = table.geometry();
    match up {
        None => g.c0(),
        Some(face) => g.remounted(face.vector(), None).c0(),
    }
}

/// The attitude a table reports at these angles with this mount:
/// `Rot(Up, outer) Rot(North, inner) C_0` (docs/conventions.md).
pub fn table_attitude(c0: &Matrix3<f64>, inner_deg: f64, outer_deg: f64) -> Matrix3<f64> {
    let (si, ci) = inner_deg.to_radians().sin_cos();
    let (so, co) = outer_deg.to_radians().sin_cos();
    // Right-handed about North (y) and Up (z) in ENU.
    let rn = Matrix3::new(ci, 0.0, si, 0.0, 1.0, 0.0, -si, 0.0, ci);
    let ru = Matrix3::new(co, -so, 0.0, so, co, 0.0, 0.0, 0.0, 1.0);
    ru * rn * c0
}

/// The nominal attitude of every configured position, in order (what the
/// executor records with each dwell).
pub fn nominal_attitudes(s1: &Stage1Config, table: &TableConfig) -> Vec<Matrix3<f64>> {
    let mut c0 = mount_c0(table, None);
    s1.positions
        .iter()
        .map(|p| {
            if p.up.is_some() {
                c0 = mount_c0(table, p.up);
            }
            table_attitude(&c0, p.inner_deg, p.outer_deg)
        })
        .collect()
}

fn check_position(p: &Stage1Position) -> Result<(), Stage1Error> {
    let c = p.c_b_n();
    let ortho = (c * c.transpose() - Matrix3::identity()).norm();
    let ordered = p.t_end_s > p.t_start_s;
    if !ordered || !ortho.is_finite() || ortho > 1e-6 {
        return Err(Stage1Error::Position {
            label: p.label.clone(),
            reason: "the recorded position is malformed (end before start, or an attitude that is not a rotation): re-record stage 1".into(),
        });
    }
    Ok(())
}

#[derive(Debug, Clone, Default)]
struct PosAcc {
    dv: Vector3<f64>,
    dt: f64,
    window_dt: f64,
    chunk_dv: Vector3<f64>,
    chunk_dt: f64,
    chunks: Vec<Vector3<f64>>,
}

/// The streaming half of stage 1: samples in, per-position averages.
pub struct Stage1Accumulator {
    fe: FrontEnd,
    s1: Stage1Config,
    positions: Vec<Stage1Position>,
    acc: Vec<PosAcc>,
    first: usize,
    buf: Vec<NavIncrement>,
    vrw_m_s2_rthz: f64,
    samples: u64,
    gyro_valid_samples: u64,
    accel_invalid_samples: u64,
}

/// Averaging chunk for the scatter check, s.
const CHUNK_S: f64 = 1.0;

impl Stage1Accumulator {
    pub fn new(cfg: &Config, mut positions: Vec<Stage1Position>) -> Result<Self, Stage1Error> {
        if positions.is_empty() {
            return Err(Stage1Error::NoPositions);
        }
        positions.iter().try_for_each(check_position)?;
        positions.sort_by(|a, b| a.t_start_s.total_cmp(&b.t_start_s));
        Self::with_positions(cfg, positions)
    }

    /// A live accumulator: the positions come one by one as the executor
    /// measures them ([`Self::add_position`]), before their data arrives.
    pub fn live(cfg: &Config) -> Result<Self, Stage1Error> {
        Self::with_positions(cfg, Vec::new())
    }

    /// Add the next position (live); returns its index for [`Self::measurement`].
    /// Positions come in time order.
    pub fn add_position(&mut self, p: Stage1Position) -> Result<usize, Stage1Error> {
        check_position(&p)?;
        if self.positions.last().is_some_and(|l| l.t_start_s > p.t_start_s) {
            return Err(Stage1Error::Position {
                label: p.label,
                reason: "positions must be added in time order".into(),
            });
        }
        self.positions.push(p);
        self.acc.push(PosAcc::default());
        Ok(self.positions.len() - 1)
    }

    /// The positions so far.
    pub fn positions(&self) -> &[Stage1Position] {
        &self.positions
    }

    fn with_positions(cfg: &Config, positions: Vec<Stage1Position>) -> Result<Self, Stage1Error> {
        let mut fcfg = cfg.engine();
        fcfg.filter.still_accel_change_m_s2 = cfg.stage1.still_accel_change_m_s2;
        // Stage 1 wants the raw accelerometer: no stage-1 compensation here.
        let fe = FrontEnd::new(&fcfg, None)?.gyros_required(false);
        Ok(Self {
            fe,
            s1: cfg.stage1.clone(),
            acc: vec![PosAcc::default(); positions.len()],
            positions,
            first: 0,
            buf: Vec::new(),
            vrw_m_s2_rthz: cfg.imu.vrw_ug_rthz * 1e-6 * 9.80665,
            samples: 0,
            gyro_valid_samples: 0,
            accel_invalid_samples: 0,
        })
    }

    pub fn push(&mut self, s: &Sample) {
        self.samples += 1;
        if s.status & status::GYROS_VALID != 0 {
            self.gyro_valid_samples += 1;
        }
        if s.status & status::ACCELS_VALID != status::ACCELS_VALID {
            self.accel_invalid_samples += 1;
        }
        self.fe.push(s, &mut self.buf);
        self.drain();
    }

    /// Whether the front-end currently calls the unit still (for a live executor).
    pub fn is_still(&self) -> bool {
        self.fe.is_still()
    }

    fn drain(&mut self) {
        let skip = self.s1.skip_s;
        for inc in self.buf.drain(..) {
            let (a, b) = (inc.t_s - inc.dt_s, inc.t_s);
            // Positions are sorted; those that ended before this increment are done.
            while self.first < self.positions.len() && self.positions[self.first].t_end_s < a {
                self.first += 1;
            }
            for (p, acc) in self.positions[self.first..].iter().zip(&mut self.acc[self.first..]) {
                if p.t_start_s > b {
                    break;
                }
                if a < p.t_start_s + skip || b > p.t_end_s {
                    continue;
                }
                acc.window_dt += inc.dt_s;
                // A bridged or re-aligned stretch is no measurement either.
                if !inc.still || inc.gap || inc.lost_samples > 0 {
                    continue;
                }
                acc.dv += inc.dv_m_s;
                acc.dt += inc.dt_s;
                acc.chunk_dv += inc.dv_m_s;
                acc.chunk_dt += inc.dt_s;
                if acc.chunk_dt >= CHUNK_S - 1e-9 {
                    acc.chunks.push(acc.chunk_dv / acc.chunk_dt);
                    acc.chunk_dv = Vector3::zeros();
                    acc.chunk_dt = 0.0;
                }
            }
        }
    }

    /// The averaged reading of position `i` so far, with its verdict.
    pub fn measurement(&self, i: usize) -> Measurement {
        let (p, acc) = (&self.positions[i], &self.acc[i]);
        let nominal_s = (p.t_end_s - p.t_start_s - self.s1.skip_s).max(0.0);
        let f = if acc.dt > 0.0 { acc.dv / acc.dt } else { Vector3::zeros() };
        let n = acc.chunks.len();
        let mut sigma = [f64::INFINITY; 3];
        let mut disturbed = None;
        if n >= 3 {
            for (j, s) in sigma.iter_mut().enumerate() {
                let mean = acc.chunks.iter().map(|c| c[j]).sum::<f64>() / n as f64;
                let var = acc.chunks.iter().map(|c| (c[j] - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
                *s = (var / n as f64).sqrt();
                // A 1 s mean scatters by VRW / sqrt(1 s).
                let expected = self.vrw_m_s2_rthz / CHUNK_S.sqrt();
                let ratio = var.sqrt() / expected;
                if ratio > self.s1.max_scatter_ratio && disturbed.is_none() {
                    disturbed = Some(format!(
                        "unsteady: the {}-axis 1-s means scatter {ratio:.1}x the accelerometer noise (imu.vrw_ug_rthz); the unit moved during the dwell",
                        ['x', 'y', 'z'][j]
                    ));
                }
            }
        }
        let still_fraction = if nominal_s > 0.0 { acc.dt / nominal_s } else { 0.0 };
        if still_fraction < self.s1.min_still_fraction {
            disturbed = Some(format!(
                "moved during the dwell: still for {:.0}% of it (stage1.min_still_fraction = {:.0}%)",
                100.0 * still_fraction,
                100.0 * self.s1.min_still_fraction
            ));
        }
        let up = p.up_body();
        Measurement {
            label: p.label.clone(),
            f_meas_m_s2: f.into(),
            f_sigma_m_s2: sigma,
            up_body: up.into(),
            disturbed,
        }
    }

    /// End of data: the fit, or the reason there is none.
    pub fn finish(mut self, cfg: &Config) -> Result<Stage1Outcome, Stage1Error> {
        self.fe.flush(&mut self.buf);
        self.drain();
        let measurements: Vec<Measurement> = (0..self.positions.len()).map(|i| self.measurement(i)).collect();
        let g = site_gravity_m_s2(&cfg.site);
        let opts = estimator::FitOptions::new(g, self.s1.table_attitude_sigma_arcsec, self.s1.outlier_sigma);
        let fit = estimator::fit(&measurements, &opts)?;
        // A position not used is fine only if the same pose was measured
        // again and that one was used (a re-measurement).
        let mut refused = Vec::new();
        for (i, rep) in fit.positions.iter().enumerate() {
            if rep.used {
                continue;
            }
            let c = self.positions[i].c_b_n();
            let remeasured = fit
                .positions
                .iter()
                .enumerate()
                .any(|(k, r)| k != i && r.used && (self.positions[k].c_b_n() - c).norm() < 1e-6);
            if !remeasured {
                refused.push((rep.label.clone(), rep.reason.clone().unwrap_or_else(|| "not usable".into())));
            }
        }
        if !refused.is_empty() {
            return Err(Stage1Error::BadPositions(refused));
        }
        Ok(Stage1Outcome {
            result: fit.result,
            positions: fit.positions,
            sigma0: fit.sigma0,
            table_sigma_arcsec: fit.table_sigma_arcsec,
            used: fit.used,
            gravity_m_s2: g,
            samples: self.samples,
            gyro_valid_samples: self.gyro_valid_samples,
            accel_invalid_samples: self.accel_invalid_samples,
            lost_samples: self.fe.counters().lost_samples,
            measurements,
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Stage1Outcome {
    pub result: AccelStage1Result,
    pub positions: Vec<PositionReport>,
    pub measurements: Vec<Measurement>,
    pub sigma0: [f64; 3],
    /// The table's attitude error as the residuals show it.
    pub table_sigma_arcsec: f64,
    pub used: usize,
    pub gravity_m_s2: f64,
    pub samples: u64,
    pub gyro_valid_samples: u64,
    pub accel_invalid_samples: u64,
    pub lost_samples: u64,
}

impl Stage1Outcome {
    /// The result file: `accel_stage1`, and the per-position table in `run`.
    pub fn to_result(&self, cfg: &Config) -> CalibrationResult {
        let mut r = CalibrationResult::new(UnitIdent {
            model: cfg.imu.model.clone(),
            serial_number: cfg.imu.serial_number.clone(),
        });
        r.accel_stage1 = Some(self.result.clone());
        let run = &mut r.run;
        run.insert("stage".into(), "accel".into());
        run.insert("config_digest".into(), cfg.digest().into());
        run.insert("gravity_m_s2".into(), self.gravity_m_s2.into());
        run.insert("positions_used".into(), self.used.into());
        run.insert("sigma0".into(), serde_json::json!(self.sigma0));
        run.insert("table_sigma_arcsec".into(), self.table_sigma_arcsec.into());
        run.insert("positions".into(), serde_json::to_value(&self.positions).unwrap_or_default());
        run.insert("samples".into(), self.samples.into());
        run.insert("lost_samples".into(), self.lost_samples.into());
        run.insert("gyro_valid_samples".into(), self.gyro_valid_samples.into());
        run.insert("accel_invalid_samples".into(), self.accel_invalid_samples.into());
        r
    }
}

/// Stage 1 over a recording: samples in order, the table-reported positions
/// (from the sidecar, or the simulator's run). For `station replay --stage accel`.
pub fn run_replay(
    cfg: &Config,
    samples: impl IntoIterator<Item = Sample>,
    positions: Vec<Stage1Position>,
) -> Result<Stage1Outcome, Stage1Error> {
    let mut acc = Stage1Accumulator::new(cfg, positions)?;
    for s in samples {
        acc.push(&s);
    }
    acc.finish(cfg)
}

/// The config a stage-1 run uses: the `[stage1]` positions as the path.
pub fn run_config(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.path = cfg.stage1.path();
    c
}

/// The config of a stage-1 run on the simulated station: the `[stage1]`
/// path, rigid mount, gyros off; the unit's `[sim.accel]` errors are the
/// same in both stages (the simulator never looks at the store).
pub fn sim_stage1_config(cfg: &Config) -> Config {
    sim_config(cfg)
}

/// [`run_config`] with the simulated station set up for stage 1: bolted
/// rigidly to the table, gyros off.
pub fn sim_config(cfg: &Config) -> Config {
    let mut c = run_config(cfg);
    c.sim.rigid_mount = true;
    c.sim.gyros_on = false;
    c
}

/// The positions of a simulated (or executed) stage-1 run from its still
/// dwells: one per path step (the initial settling dwell is not a position),
/// with the table-reported attitude.
pub fn positions_from_dwells(dwells: &[StillDwell]) -> Vec<Stage1Position> {
    dwells
        .iter()
        .filter_map(|d| {
            let step = d.step?;
            let c = d.c_b_n_reported?;
            Some(Stage1Position {
                label: format!("P{:02}", step + 1),
                t_start_s: d.t_start_s,
                t_end_s: d.t_end_s,
                c_b_n: c,
                inner_deg: d.inner_deg,
                outer_deg: d.outer_deg,
            })
        })
        .collect()
}

/// The capture sidecar key under which a stage-1 recording carries its
/// table-reported positions (a JSON array of [`Stage1Position`]).
pub const SIDECAR_KEY: &str = "stage1_positions";

/// The sidecar value for these positions.
pub fn positions_to_sidecar(positions: &[Stage1Position]) -> serde_json::Value {
    serde_json::to_value(positions).unwrap_or_default()
}

/// The positions a recording's sidecar carries (its free `extra` fields).
pub fn positions_from_sidecar(
    extra: &std::collections::BTreeMap<String, serde_json::Value>,
) -> Result<Vec<Stage1Position>, Stage1Error> {
    let v = extra.get(SIDECAR_KEY).ok_or(Stage1Error::NoPositions)?;
    serde_json::from_value(v.clone()).map_err(|e| Stage1Error::Position {
        label: SIDECAR_KEY.into(),
        reason: format!("the sidecar's positions cannot be read ({e}): re-record stage 1"),
    })
}

/// Stage 1 end to end on the simulated station, offline at full speed:
/// the `[stage1]` path on the simulated table (rigid mount, gyros off),
/// streamed through the accumulator. Returns the outcome, the simulator's
/// run (truth, dwells) and the positions (for a recording's sidecar).
pub fn run_simulated(cfg: &Config) -> Result<(Stage1Outcome, crate::simrun::SimRun, Vec<Stage1Position>), Stage1Error> {
    let scfg = sim_config(cfg);
    let (_, dwells, _, _) = crate::simrun::lay_out(&scfg).map_err(|e| Stage1Error::Sim(e.to_string()))?;
    let positions = positions_from_dwells(&dwells);
    let mut acc = Stage1Accumulator::new(&scfg, positions.clone())?;
    let sim = crate::simrun::simulate(&scfg, &mut |s| acc.push(s)).map_err(|e| Stage1Error::Sim(e.to_string()))?;
    Ok((acc.finish(&scfg)?, sim, positions))
}
