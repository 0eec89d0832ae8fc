//! The simulated station run offline at full speed: the configured path on
//! the simulated table (or by a simulated operator), one `Sample` per IMU
//! sample, plus the truth the run was made from.
//!
//! This is the glue between the station's config (`[site]`, `[imu]`,
//! `[table]`, `[path]`) and the simulator in `station_drivers::sim`, whose
//! physics knows nothing of the engine.
//!
//! "sim" in four places, one job each: `station_drivers::sim` is the
//! simulator (physics, the simulated IMU and table, their servers; it knows
//! nothing of `station.toml`); `station::simrun` maps the station's config
//! onto it (the offline run, the truth, the devices' `ServeConfig`);
//! `station::daemon::sim` starts its devices in-process for a run with
//! `interface.kind` or `table.kind = "sim"`; `station::cli::sim` is the
//! `station sim` command.

use serde::Serialize;
use station_drivers::imu::Sample;
use station_drivers::sim::faults::FaultInjector;
use station_drivers::sim::{
    ImuNominal, Motion, OperatorTimelineBuilder, SimConfig, SimImu, Site, StepMark, StillDwell, TableAxis,
    TableTimelineBuilder,
};

use crate::config::{Config, ConfigIssue, ImuConfig, SiteConfig, TableKind};
use crate::path::{compile, BodyAxis, Op, TurnAxis};
use crate::result::{
    AccelExtended, AccelResult, AccelStage1Result, CalibrationResult, GyroResult, LeverArms, LowerMisalignment,
    Misalignment, UnitIdent,
};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the config cannot be simulated:\n{}", .0.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Config(Vec<ConfigIssue>),
    #[error("path op {index} cannot be simulated: {reason}")]
    Path { index: usize, reason: String },
}

/// What a simulated run was made from, beside its samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimRun {
    /// The true parameters in the ICD result schema (sigmas 0). `gyro` and
    /// `accel` are the stage-2 truth (`accel` with every accelerometer
    /// error of `[sim.accel]`); `accel_stage1` the stage-1 truth.
    pub truth: CalibrationResult,
    /// Every still dwell, with the table-reported attitude (stage 1).
    pub dwells: Vec<StillDwell>,
    pub steps: Vec<StepMark>,
    /// Samples generated (including dropped ones).
    pub samples: u64,
    /// Samples dropped by fault injection (`sim.faults.drop_probability`).
    pub dropped_samples: u64,
    pub duration_s: f64,
}

pub fn site(s: &SiteConfig) -> Site {
    Site::new(s.latitude_deg, s.height_m, s.gravity_m_s2)
}

pub fn imu_nominal(i: &ImuConfig) -> ImuNominal {
    ImuNominal {
        sample_rate_hz: i.sample_rate_hz,
        gyro_pulse_arcsec: i.gyro_pulse_arcsec,
        accel_pulse_m_s: i.accel_pulse_m_s,
    }
}

fn mis(m: &station_drivers::sim::MisalignmentArcsec) -> Misalignment {
    Misalignment { xy: m.xy, xz: m.xz, yx: m.yx, yz: m.yz, zx: m.zx, zy: m.zy }
}

/// The true parameters of the simulated unit, ICD result schema, sigmas 0.
pub fn truth(cfg: &Config) -> CalibrationResult {
    let s: &SimConfig = &cfg.sim;
    let mut r = CalibrationResult::new(UnitIdent {
        model: cfg.imu.model.clone(),
        serial_number: cfg.imu.serial_number.clone(),
    });
    r.gyro = Some(GyroResult {
        bias_deg_h: s.gyro.bias_deg_h,
        scale_factor_ppm: s.gyro.scale_factor_ppm,
        misalignment_arcsec: mis(&s.gyro.misalignment_arcsec),
        ..GyroResult::default()
    });
    // Whatever any store holds: the unit's own errors.
    let a = &s.accel;
    let lower = LowerMisalignment::from_array(a.misalignment_arcsec.to_array());
    r.accel = Some(AccelResult {
        bias_m_s2: a.turn_on_bias_m_s2,
        extended: Some(AccelExtended {
            scale_factor_ppm: a.scale_factor_ppm,
            misalignment_arcsec: lower,
            lever_arms_m: LeverArms { y: a.lever_arm_y_m, z: a.lever_arm_z_m },
            time_delay_s: a.time_delay_s,
            ..AccelExtended::default()
        }),
        ..AccelResult::default()
    });
    // Stage 1's six misalignments: the upper three are zero in the
    // accelerometers' own frame.
    r.accel_stage1 = Some(AccelStage1Result {
        bias_m_s2: a.bias_m_s2,
        scale_factor_ppm: a.scale_factor_ppm,
        misalignment_arcsec: Misalignment { yx: lower.yx, zx: lower.zx, zy: lower.zy, ..Misalignment::default() },
        ..AccelStage1Result::default()
    });
    r.run.insert("truth".into(), serde_json::Value::Bool(true));
    r.run.insert("sim_seed".into(), serde_json::json!(s.seed));
    r.run.insert("config_digest".into(), serde_json::json!(cfg.digest()));
    r
}

/// The motion of a whole path, laid out in time.
pub enum PathMotion {
    Table(Box<station_drivers::sim::timeline::TableTimeline>),
    Operator(station_drivers::sim::timeline::OperatorTimeline),
}

/// Lay the configured path out in time on the simulated table or operator.
pub fn lay_out(cfg: &Config) -> Result<(PathMotion, Vec<StillDwell>, Vec<StepMark>, f64), SimError> {
    let ops = compile(&cfg.path, &cfg.table);
    if cfg.table.kind == TableKind::None {
        let mut b = OperatorTimelineBuilder::new(&cfg.sim);
        for (index, op) in ops.iter().enumerate() {
            match op {
                Op::StepStart { index, name } => b.step_start(*index, name),
                Op::Dwell { seconds } => b.dwell(*seconds),
                Op::Reorient { up, mark_axis, .. } => b.reorient(up.vector(), mark_axis.map(BodyAxis::vector)),
                Op::Turn { axis: TurnAxis::Vertical | TurnAxis::Outer, deg, rate_deg_s } => {
                    b.turn_vertical(*deg, *rate_deg_s)
                }
                Op::Turn { axis: TurnAxis::Inner, .. } | Op::MoveTo { .. } => {
                    return Err(SimError::Path {
                        index,
                        reason: "table motion on an operator path (table.kind = \"none\")".into(),
                    })
                }
            }
        }
        let (tl, dwells, steps) = b.finish();
        let d = tl.duration_s;
        Ok((PathMotion::Operator(tl), dwells, steps, d))
    } else {
        let mut b = TableTimelineBuilder::new(cfg.table.geometry(), &cfg.sim);
        let axis_of = |index: usize, a: TurnAxis| match a {
            TurnAxis::Outer | TurnAxis::Vertical => Ok(TableAxis::Outer),
            TurnAxis::Inner if cfg.table.axes >= 2 => Ok(TableAxis::Inner),
            TurnAxis::Inner => Err(SimError::Path { index, reason: "the table has no inner axis".into() }),
        };
        for (index, op) in ops.iter().enumerate() {
            match op {
                Op::StepStart { index, name } => b.step_start(*index, name),
                Op::Dwell { seconds } => b.dwell(*seconds),
                Op::Reorient { up, inner_axis, .. } => b.remount(up.vector(), inner_axis.map(BodyAxis::vector)),
                Op::Turn { axis, deg, rate_deg_s } => b.turn(axis_of(index, *axis)?, *deg, *rate_deg_s),
                Op::MoveTo { axis, deg, rate_deg_s } => b.move_to(axis_of(index, *axis)?, *deg, *rate_deg_s),
            }
        }
        let (tl, dwells, steps) = b.finish();
        let d = tl.duration_s;
        Ok((PathMotion::Table(Box::new(tl)), dwells, steps, d))
    }
}

/// Run the configured path offline on the simulated station, calling `sink`
/// for every sample in order. Deterministic given `cfg.sim.seed`.
pub fn simulate(cfg: &Config, sink: &mut dyn FnMut(&Sample)) -> Result<SimRun, SimError> {
    let issues = cfg.check();
    if !issues.is_empty() {
        return Err(SimError::Config(issues));
    }
    let (motion, dwells, steps, duration_s) = lay_out(cfg)?;
    let mut imu = SimImu::new(&cfg.sim, site(&cfg.site), imu_nominal(&cfg.imu));
    let n = (duration_s * cfg.imu.sample_rate_hz).ceil() as u64;
    let dropped = match &motion {
        PathMotion::Table(m) => run_samples(&mut imu, m.as_ref(), n, &cfg.sim, sink),
        PathMotion::Operator(m) => run_samples(&mut imu, m, n, &cfg.sim, sink),
    };
    Ok(SimRun { truth: truth(cfg), dwells, steps, samples: n, dropped_samples: dropped, duration_s })
}

fn run_samples<M: Motion>(imu: &mut SimImu, m: &M, n: u64, sim: &SimConfig, sink: &mut dyn FnMut(&Sample)) -> u64 {
    let mut faults = FaultInjector::new(&sim.faults, 1.0 / imu.sample_interval_s(), sim.seed);
    for _ in 0..n {
        let s = imu.step(m);
        if !faults.drop_sample() {
            sink(&s);
        }
    }
    faults.counts.dropped_samples
}

/// Convenience for tests: all samples in memory (2000 Hz x 30 min is 3.6 M
/// samples, about 140 MB; prefer `simulate` with a streaming sink).
pub fn simulate_to_vec(cfg: &Config) -> Result<(Vec<Sample>, SimRun), SimError> {
    let mut v = Vec::new();
    let run = simulate(cfg, &mut |s| v.push(*s))?;
    Ok((v, run))
}

/// The simulated devices this config describes (`[sim]`, the site, the
/// IMU's resolution and rate, the table's geometry, the operator when there
/// is no table), on no table port yet: [`serve_config`] (`station sim
/// serve`) and the daemon's in-process devices (`daemon::sim`) say where.
pub fn devices_config(cfg: &Config) -> station_drivers::sim::ServeConfig {
    station_drivers::sim::ServeConfig {
        sim: cfg.sim.clone(),
        site: site(&cfg.site),
        nominal: imu_nominal(&cfg.imu),
        geometry: cfg.table.geometry(),
        operator: cfg.table.kind == TableKind::None,
        table_address: None,
        table_pty: false,
        imu_link: None,
        duration_s: None,
    }
}

/// The live mock devices for this config (`station sim serve`): the IMU on
/// a pty, the table on `table.address` (unless `table_address` overrides
/// it) and on a pty.
pub fn serve_config(cfg: &Config, table_address: Option<String>) -> station_drivers::sim::ServeConfig {
    station_drivers::sim::ServeConfig {
        table_address: Some(table_address.unwrap_or_else(|| cfg.table.address.clone())),
        table_pty: true,
        ..devices_config(cfg)
    }
}
