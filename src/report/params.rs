//! The result's parameters as one flat list: the unit every report, export,
//! plot and history table iterates over, in one fixed order.

use crate::result::{CalibrationResult, LowerMisalignment, Misalignment};

/// Which block of the result file a parameter comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Group {
    Gyro,
    Accel,
    AccelStage1,
}

impl Group {
    /// The result file's key for the block.
    pub fn key(self) -> &'static str {
        match self {
            Group::Gyro => "gyro",
            Group::Accel => "accel",
            Group::AccelStage1 => "accel_stage1",
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            Group::Gyro => "Gyro",
            Group::Accel => "Accelerometer (stage 2)",
            Group::AccelStage1 => "Accelerometer (stage 1)",
        }
    }
}

/// The kind of parameter within a block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kind {
    Bias,
    ScaleFactor,
    Misalignment,
    /// The size effect (extended model): `y_x` = the y accelerometer's x offset.
    LeverArm,
    /// The accelerometer delay (extended model).
    TimeDelay,
}

impl Kind {
    pub fn key(self) -> &'static str {
        match self {
            Kind::Bias => "bias",
            Kind::ScaleFactor => "scale_factor",
            Kind::Misalignment => "misalignment",
            Kind::LeverArm => "lever_arm",
            Kind::TimeDelay => "time_delay",
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            Kind::Bias => "bias",
            Kind::ScaleFactor => "scale factor error",
            Kind::Misalignment => "misalignment",
            Kind::LeverArm => "accelerometer position (size effect)",
            Kind::TimeDelay => "delay",
        }
    }
}

/// One calibrated number with its 1-sigma, in the result file's units.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub group: Group,
    pub kind: Kind,
    /// `x`, `y`, `z` for vectors, `xy` ... `zy` for misalignments.
    pub key: &'static str,
    pub value: f64,
    pub sigma: f64,
    /// The unit as written in reports and exports (`deg/h`, `ppm`, `arcsec`, `m/s^2`).
    pub unit: &'static str,
}

impl Param {
    /// A stable identifier, `gyro.bias.x`: the key of convergence histories
    /// and history tables.
    pub fn id(&self) -> String {
        format!("{}.{}.{}", self.group.key(), self.kind.key(), self.key)
    }

    /// The paper's symbol, also the engine's state name (`STATE_NAMES`):
    /// `eps_x`, `dk_y`, `M_xz`, `nabla_z`; stage-1 parameters get their own.
    pub fn symbol(&self) -> String {
        match (self.group, self.kind) {
            (Group::Gyro, Kind::Bias) => format!("eps_{}", self.key),
            (Group::Gyro, Kind::ScaleFactor) => format!("dk_{}", self.key),
            (Group::Gyro, Kind::Misalignment) => format!("M_{}", self.key),
            (Group::Accel, Kind::Bias) => format!("nabla_{}", self.key),
            // The extended model's states (`STATE_NAMES`).
            (Group::Accel, Kind::ScaleFactor) => format!("dka_{}", self.key),
            (Group::Accel, Kind::Misalignment) => format!("Ma_{}", self.key),
            (_, Kind::LeverArm) => format!("r{}", self.key),
            (_, Kind::TimeDelay) => "tau".into(),
            (Group::AccelStage1, Kind::Bias) => format!("nabla1_{}", self.key),
            (Group::AccelStage1, Kind::ScaleFactor) => format!("dKa_{}", self.key),
            (Group::AccelStage1, Kind::Misalignment) => format!("Ma_{}", self.key),
        }
    }
}

pub const AXES: [&str; 3] = ["x", "y", "z"];
/// The size-effect keys: accelerometer, then offset axis.
pub const LEVER_KEYS: [&str; 6] = ["y_x", "y_y", "y_z", "z_x", "z_y", "z_z"];

fn push3(out: &mut Vec<Param>, group: Group, kind: Kind, unit: &'static str, v: &[f64; 3], s: &[f64; 3]) {
    for i in 0..3 {
        out.push(Param { group, kind, key: AXES[i], value: v[i], sigma: s[i], unit });
    }
}

fn push_mis(out: &mut Vec<Param>, group: Group, v: &Misalignment, s: &Misalignment) {
    let (v, s) = (v.to_array(), s.to_array());
    for i in 0..6 {
        out.push(Param {
            group,
            kind: Kind::Misalignment,
            key: Misalignment::KEYS[i],
            value: v[i],
            sigma: s[i],
            unit: "arcsec",
        });
    }
}

/// Every parameter the result carries, in a fixed order: gyro (bias, scale
/// factor, misalignment), stage-2 accel bias, stage-1 accel.
pub fn parameters(r: &CalibrationResult) -> Vec<Param> {
    let mut out = Vec::with_capacity(33);
    if let Some(g) = &r.gyro {
        push3(&mut out, Group::Gyro, Kind::Bias, "deg/h", &g.bias_deg_h, &g.bias_sigma_deg_h);
        push3(&mut out, Group::Gyro, Kind::ScaleFactor, "ppm", &g.scale_factor_ppm, &g.scale_factor_sigma_ppm);
        push_mis(&mut out, Group::Gyro, &g.misalignment_arcsec, &g.misalignment_sigma_arcsec);
    }
    if let Some(a) = &r.accel {
        push3(&mut out, Group::Accel, Kind::Bias, "m/s^2", &a.bias_m_s2, &a.bias_sigma_m_s2);
        if let Some(x) = &a.extended {
            push3(&mut out, Group::Accel, Kind::ScaleFactor, "ppm", &x.scale_factor_ppm, &x.scale_factor_sigma_ppm);
            let (v, s) = (x.misalignment_arcsec.to_array(), x.misalignment_sigma_arcsec.to_array());
            for i in 0..3 {
                let (group, kind, key) = (Group::Accel, Kind::Misalignment, LowerMisalignment::KEYS[i]);
                out.push(Param { group, kind, key, value: v[i], sigma: s[i], unit: "arcsec" });
            }
            let (l, ls) = (&x.lever_arms_m, &x.lever_arms_sigma_m);
            for (i, key) in LEVER_KEYS.iter().enumerate() {
                let (value, sigma) = if i < 3 { (l.y[i], ls.y[i]) } else { (l.z[i - 3], ls.z[i - 3]) };
                out.push(Param { group: Group::Accel, kind: Kind::LeverArm, key, value, sigma, unit: "m" });
            }
            out.push(Param {
                group: Group::Accel,
                kind: Kind::TimeDelay,
                key: "tau",
                value: x.time_delay_s,
                sigma: x.time_delay_sigma_s,
                unit: "s",
            });
        }
    }
    if let Some(a) = &r.accel_stage1 {
        push3(&mut out, Group::AccelStage1, Kind::Bias, "m/s^2", &a.bias_m_s2, &a.bias_sigma_m_s2);
        push3(&mut out, Group::AccelStage1, Kind::ScaleFactor, "ppm", &a.scale_factor_ppm, &a.scale_factor_sigma_ppm);
        push_mis(&mut out, Group::AccelStage1, &a.misalignment_arcsec, &a.misalignment_sigma_arcsec);
    }
    out
}
