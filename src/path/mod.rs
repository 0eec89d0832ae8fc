//! The calibration path as data: steps, axes, angles, rates and dwells.
//!
//! A path is written either for a rate table (orientations as table axis
//! angles, turns about the `outer` or `inner` axis) or for an operator on a
//! leveled base (orientations as the IMU face that points `up`, turns about
//! the `vertical`). [`compile`] turns a path into a flat list of [`Op`]s that
//! the live executor, the offline simulator and the covariance planner all
//! follow, so that they cannot disagree about what the path is.

use serde::{Deserialize, Serialize};

use crate::engine::check::Checker;
use crate::table::{TableConfig, TableKind};

pub mod executor;
/// The path's predicted sigmas. Not re-exported here: it reads the whole
/// station config, which holds a [`PathConfig`], so the path's own types
/// stay free of it.
pub mod predict;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TurnAxis {
    /// The table's outer axis (vertical).
    Outer,
    /// The table's inner axis (horizontal, carried by the outer).
    Inner,
    /// An operator's turn about the local vertical, on a leveled base.
    Vertical,
}

/// An IMU face, for operator re-mounts: "+x", "-z", ...
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BodyAxis {
    #[serde(rename = "+x")]
    PlusX,
    #[serde(rename = "-x")]
    MinusX,
    #[serde(rename = "+y")]
    PlusY,
    #[serde(rename = "-y")]
    MinusY,
    #[serde(rename = "+z")]
    PlusZ,
    #[serde(rename = "-z")]
    MinusZ,
}

impl BodyAxis {
    pub fn vector(self) -> [f64; 3] {
        match self {
            BodyAxis::PlusX => [1.0, 0.0, 0.0],
            BodyAxis::MinusX => [-1.0, 0.0, 0.0],
            BodyAxis::PlusY => [0.0, 1.0, 0.0],
            BodyAxis::MinusY => [0.0, -1.0, 0.0],
            BodyAxis::PlusZ => [0.0, 0.0, 1.0],
            BodyAxis::MinusZ => [0.0, 0.0, -1.0],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            BodyAxis::PlusX => "+X",
            BodyAxis::MinusX => "-X",
            BodyAxis::PlusY => "+Y",
            BodyAxis::MinusY => "-Y",
            BodyAxis::PlusZ => "+Z",
            BodyAxis::MinusZ => "-Z",
        }
    }
}

/// One turn, then a still dwell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Turn {
    pub axis: TurnAxis,
    /// Signed angle, right-handed about the axis (positive `vertical` and
    /// `outer` is counter-clockwise seen from above). May exceed 360.
    pub deg: f64,
    pub rate_deg_s: f64,
    /// Still time after the turn.
    #[serde(default = "default_dwell_s")]
    pub dwell_s: f64,
}

fn default_dwell_s() -> f64 {
    20.0
}

/// One step of the path: reach an orientation, settle, then turn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    pub name: String,
    /// Table: absolute inner-axis angle to reach before the step (a 2-axis table).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner_deg: Option<f64>,
    /// Table: absolute outer-axis angle to reach before the step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outer_deg: Option<f64>,
    /// Operator: the IMU face to put up before the step (a re-mount).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<BodyAxis>,
    /// Table re-mount (with `up`): the body axis to lay along the table's
    /// inner axis. Default: the current one if it is far from `up`, else the
    /// next body axis after `up` (x -> y -> z -> x).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner_axis: Option<BodyAxis>,
    /// Operator (with `up`): the body axis to point at the leveled base's
    /// reference mark, so that the face changes are the rotations planned
    /// (the prediction takes the mark as north). Default: any heading.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mark_axis: Option<BodyAxis>,
    /// Still time once the orientation is reached, before the first turn.
    #[serde(default = "default_dwell_s")]
    pub settle_s: f64,
    #[serde(default)]
    pub turns: Vec<Turn>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PathToml")]
pub struct PathConfig {
    pub name: String,
    /// Still time at the very start, for coarse alignment.
    pub align_s: f64,
    pub steps: Vec<Step>,
}

/// A built-in path, by name (`path.preset`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathPreset {
    /// `table-5-step` (was `lab`), the default: five steps on the two-axis
    /// table with three re-mounts, about 27 minutes.
    Lab,
    /// `table-5-step-long` (was `long`): the same layout, certification
    /// grade, about 80 minutes.
    Long,
    /// `operator-6-face` (was `field`): an operator on a leveled base, six
    /// faces up in turn, about 18 minutes.
    Field,
    /// `paper`: the paper's six-step path on the two-axis table, with the
    /// re-mounts a two-axis table needs for it.
    Paper,
    /// `operator-18-face`: an operator on a leveled base, every face up
    /// three times with a body axis at the base's mark, most face changes a
    /// half turn about a horizontal axis, about 22 minutes: the extended
    /// model's gyro 1-sigma within 1.23x of a unit with perfect
    /// accelerometers (predicted, and simulated on 10 seeds; issue 13,
    /// docs/method.md section 5).
    FieldFlips,
}

impl PathPreset {
    pub const ALL: [PathPreset; 5] =
        [PathPreset::Lab, PathPreset::Long, PathPreset::Field, PathPreset::Paper, PathPreset::FieldFlips];

    pub fn path(self) -> PathConfig {
        match self {
            PathPreset::Lab => default_table_path(),
            PathPreset::Long => long_table_path(),
            PathPreset::Field => default_operator_path(),
            PathPreset::Paper => paper_table_path(),
            PathPreset::FieldFlips => operator_flip_path(),
        }
    }

    /// The name to write in `path.preset`.
    pub fn name(self) -> &'static str {
        match self {
            PathPreset::Lab => "table-5-step",
            PathPreset::Long => "table-5-step-long",
            PathPreset::Field => "operator-6-face",
            PathPreset::Paper => "paper",
            PathPreset::FieldFlips => "operator-18-face",
        }
    }

    /// The old name, still accepted with a warning.
    pub fn deprecated_name(self) -> Option<&'static str> {
        match self {
            PathPreset::Lab => Some("lab"),
            PathPreset::Long => Some("long"),
            PathPreset::Field => Some("field"),
            PathPreset::Paper | PathPreset::FieldFlips => None,
        }
    }

    /// A preset by its name or old name; the old name is returned with it
    /// (for the deprecation warning).
    pub fn by_name(name: &str) -> Result<(PathPreset, Option<&'static str>), String> {
        for p in Self::ALL {
            if p.name() == name {
                return Ok((p, None));
            }
            if p.deprecated_name() == Some(name) {
                return Ok((p, p.deprecated_name()));
            }
        }
        Err(format!(
            "path.preset = {name:?} is not a preset: use one of {}",
            Self::ALL.map(|p| format!("{:?}", p.name())).join(", ")
        ))
    }

    /// The filter model a config with this preset gets when `filter.model`
    /// is not set: the field path has no stage 1 behind it, so the extended
    /// model (the whole unit from the same data); the lab paths, the paper's 21.
    pub fn default_filter_model(self) -> crate::engine::FilterModel {
        use crate::engine::FilterModel;
        match self {
            PathPreset::Field | PathPreset::FieldFlips => FilterModel::Extended,
            PathPreset::Lab | PathPreset::Long | PathPreset::Paper => FilterModel::Paper21,
        }
    }
}

/// Which filter model a config file's text gets and why: `filter.model`
/// when it is written, else its path preset's default
/// ([`PathPreset::default_filter_model`]). `None` for the model: the text
/// does not parse (the caller reports that).
pub fn filter_model_choice(text: Option<&str>) -> (Option<crate::engine::FilterModel>, String) {
    use crate::engine::FilterModel;
    let Some(text) = text else {
        let p = PathPreset::Lab;
        let m = p.default_filter_model();
        return (Some(m), format!("the built-in defaults: path preset \"{}\" uses \"{}\"", p.name(), m.name()));
    };
    let Ok(raw) = toml::from_str::<toml::Table>(text) else { return (None, String::new()) };
    let written = raw.get("filter").and_then(|f| f.get("model")).and_then(|m| m.as_str());
    if let Some(w) = written {
        let m = match w {
            "extended" => FilterModel::Extended,
            _ => FilterModel::Paper21,
        };
        return (Some(m), "filter.model is set in the file (it wins over the path preset's default)".into());
    }
    let path = raw.get("path");
    let preset = path.and_then(|p| p.get("preset")).and_then(|p| p.as_str());
    match preset.map(PathPreset::by_name) {
        Some(Ok((p, _))) => {
            let m = p.default_filter_model();
            (Some(m), format!("filter.model not set: path preset \"{}\" uses \"{}\"", p.name(), m.name()))
        }
        Some(Err(_)) => (None, String::new()),
        None if path.is_some_and(|p| p.get("steps").is_some()) => {
            (Some(FilterModel::Paper21), "filter.model not set: a path of its own steps uses \"paper21\"".into())
        }
        None => {
            let p = PathPreset::Lab;
            let m = p.default_filter_model();
            (Some(m), format!("filter.model not set: the default path preset \"{}\" uses \"{}\"", p.name(), m.name()))
        }
    }
}

/// The warning for a deprecated preset name.
pub fn deprecation_warning(old: &str, preset: PathPreset) -> String {
    format!("path.preset = \"{old}\" is deprecated: write path.preset = \"{}\" (the same path)", preset.name())
}

/// `[path]` as written: a preset, or steps of one's own; `name` and
/// `align_s` may adjust either.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PathToml {
    preset: Option<String>,
    name: Option<String>,
    align_s: Option<f64>,
    steps: Option<Vec<Step>>,
}

impl TryFrom<PathToml> for PathConfig {
    type Error = String;

    fn try_from(t: PathToml) -> Result<Self, String> {
        let mut p = match (t.preset, t.steps) {
            (Some(_), Some(_)) => {
                return Err("path.preset and path.steps are both given: keep one (a preset is a whole path)".into())
            }
            (Some(name), None) => {
                let (preset, old) = PathPreset::by_name(&name)?;
                if let Some(old) = old {
                    tracing::warn!("{}", deprecation_warning(old, preset));
                }
                preset.path()
            }
            (None, Some(steps)) => PathConfig { name: "custom path".into(), steps, ..default_table_path() },
            (None, None) => default_table_path(),
        };
        if let Some(name) = t.name {
            p.name = name;
        }
        if let Some(a) = t.align_s {
            p.align_s = a;
        }
        Ok(p)
    }
}

impl Default for PathConfig {
    fn default() -> Self {
        default_table_path()
    }
}

/// One thing to do, in order. Angles in degrees, times in seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Op {
    /// Marks the start of path step `index` (0-based).
    StepStart { index: usize, name: String },
    /// Move a table axis to an absolute angle the short way (|delta| <= 180).
    MoveTo { axis: TurnAxis, deg: f64, rate_deg_s: f64 },
    /// Turn an axis by a signed angle (table: rate mode or profiled move;
    /// operator: a hand turn about the vertical).
    Turn { axis: TurnAxis, deg: f64, rate_deg_s: f64 },
    /// Operator: put the unit with this face up on the leveled base or, on a
    /// table, on the table top with `inner_axis` along the inner axis.
    Reorient {
        up: BodyAxis,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        inner_axis: Option<BodyAxis>,
        /// Operator: the body axis to point at the base's reference mark.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        mark_axis: Option<BodyAxis>,
    },
    /// Keep the unit still.
    Dwell { seconds: f64 },
}

/// The path as ops. The table-or-operator choice comes from `table.kind`.
pub fn compile(path: &PathConfig, table: &TableConfig) -> Vec<Op> {
    let mut ops = vec![Op::Dwell { seconds: path.align_s }];
    let move_rate = table.rate_limit_deg_s.min(20.0);
    for (index, step) in path.steps.iter().enumerate() {
        ops.push(Op::StepStart { index, name: step.name.clone() });
        if let Some(up) = step.up {
            ops.push(Op::Reorient { up, inner_axis: step.inner_axis, mark_axis: step.mark_axis });
        }
        if let Some(deg) = step.inner_deg {
            ops.push(Op::MoveTo { axis: TurnAxis::Inner, deg, rate_deg_s: move_rate });
        }
        if let Some(deg) = step.outer_deg {
            ops.push(Op::MoveTo { axis: TurnAxis::Outer, deg, rate_deg_s: move_rate });
        }
        ops.push(Op::Dwell { seconds: step.settle_s });
        for turn in &step.turns {
            ops.push(Op::Turn { axis: turn.axis, deg: turn.deg, rate_deg_s: turn.rate_deg_s });
            ops.push(Op::Dwell { seconds: turn.dwell_s });
        }
    }
    ops
}

/// Nominal duration of the path in seconds (moves at their rates, no ramps).
pub fn nominal_duration_s(ops: &[Op]) -> f64 {
    ops.iter()
        .map(|op| match op {
            Op::Dwell { seconds } => *seconds,
            Op::Turn { deg, rate_deg_s, .. } => deg.abs() / rate_deg_s.abs().max(1e-9),
            Op::MoveTo { rate_deg_s, .. } => 90.0 / rate_deg_s.abs().max(1e-9),
            Op::Reorient { .. } => 30.0,
            Op::StepStart { .. } => 0.0,
        })
        .sum()
}

impl PathConfig {
    pub fn check(&self, c: &mut Checker, table: &TableConfig) {
        c.non_empty("name", &self.name);
        c.range("align_s", self.align_s, 10.0, 3600.0, "s");
        if self.steps.is_empty() {
            c.fail("steps", "the path has no steps");
        }
        let operator = table.kind == TableKind::None;
        for (i, step) in self.steps.iter().enumerate() {
            c.section(&format!("steps[{i}]"), |c| {
                c.range("settle_s", step.settle_s, 0.0, 3600.0, "s");
                if operator && (step.inner_deg.is_some() || step.outer_deg.is_some()) {
                    c.fail(
                        "inner_deg",
                        "table angles need a table, but table.kind = \"none\": use `up` for an operator path",
                    );
                }
                if let Some(inner) = step.inner_axis {
                    match step.up {
                        _ if operator => c.fail("inner_axis", "an inner axis needs a table (table.kind = \"none\")"),
                        None => c.fail("inner_axis", "an inner axis is for a re-mount: give the face `up` too"),
                        Some(up) if dot(up.vector(), inner.vector()) != 0.0 => c.fail(
                            "inner_axis",
                            format!(
                                "{} is not horizontal with {} up: the inner axis must be perpendicular to `up`",
                                inner.name(),
                                up.name()
                            ),
                        ),
                        Some(_) => {}
                    }
                }
                if let Some(mark) = step.mark_axis {
                    match step.up {
                        _ if !operator => c.fail(
                            "mark_axis",
                            "a mark axis is for an operator on a leveled base (table.kind = \"none\"): on a table use inner_axis",
                        ),
                        None => c.fail("mark_axis", "a mark axis is for putting a face up: give the face `up` too"),
                        Some(up) if dot(up.vector(), mark.vector()) != 0.0 => c.fail(
                            "mark_axis",
                            format!(
                                "{} is not horizontal with {} up: the axis pointed at the mark must be perpendicular to `up`",
                                mark.name(),
                                up.name()
                            ),
                        ),
                        Some(_) => {}
                    }
                }
                if table.axes < 2 && step.inner_deg.is_some() {
                    c.fail("inner_deg", "the table has one axis (table.axes = 1)");
                }
                for v in [step.inner_deg, step.outer_deg].into_iter().flatten() {
                    if !v.is_finite() || !(-360.0..=360.0).contains(&v) {
                        c.fail("inner_deg", format!("{v} deg: table angles are -360 to 360"));
                    }
                }
                for (j, t) in step.turns.iter().enumerate() {
                    c.section(&format!("turns[{j}]"), |c| {
                        c.range("deg", t.deg.abs(), 1.0, 36000.0, "deg (absolute value)");
                        c.range(
                            "rate_deg_s",
                            t.rate_deg_s,
                            0.1,
                            table.rate_limit_deg_s,
                            "deg/s (table.rate_limit_deg_s)",
                        );
                        c.range("dwell_s", t.dwell_s, 0.0, 3600.0, "s");
                        match (operator, t.axis) {
                            (true, TurnAxis::Outer | TurnAxis::Inner) => {
                                c.fail("axis", "no table (table.kind = \"none\"): operators turn about \"vertical\"")
                            }
                            (false, TurnAxis::Inner) if table.axes < 2 => {
                                c.fail("axis", "the table has no inner axis (table.axes = 1)")
                            }
                            _ => {}
                        }
                    });
                }
            });
        }
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn turn(axis: TurnAxis, deg: f64, rate_deg_s: f64, dwell_s: f64) -> Turn {
    Turn { axis, deg, rate_deg_s, dwell_s }
}

fn table_step(name: &str, inner_deg: f64, outer_deg: f64, settle_s: f64, turns: Vec<Turn>) -> Step {
    Step {
        name: name.into(),
        inner_deg: Some(inner_deg),
        outer_deg: Some(outer_deg),
        up: None,
        inner_axis: None,
        mark_axis: None,
        settle_s,
        turns,
    }
}

fn remount_step(name: &str, up: BodyAxis, inner_axis: BodyAxis, settle_s: f64, turns: Vec<Turn>) -> Step {
    Step {
        name: name.into(),
        inner_deg: Some(0.0),
        outer_deg: Some(0.0),
        up: Some(up),
        inner_axis: Some(inner_axis),
        mark_axis: None,
        settle_s,
        turns,
    }
}

/// Half turns there and back, each followed by a dwell: a half turn keeps
/// the error of the axes perpendicular to the turn (a full turn cancels it),
/// and the dwell between lets the filter see the tilt it left.
fn half_turns(axis: TurnAxis, n: usize, rate_deg_s: f64, dwell_s: f64) -> Vec<Turn> {
    let mut v: Vec<Turn> = (0..n).map(|_| turn(axis, 180.0, rate_deg_s, dwell_s)).collect();
    v.extend((0..n).map(|_| turn(axis, -180.0, rate_deg_s, dwell_s)));
    v
}

/// Half turns plus a long multi-revolution turn each way about a horizontal
/// axis: the revolutions multiply that axis's scale-factor error into a tilt.
fn horizontal_turns(n_half: usize, revolutions_deg: f64, dwell_s: f64) -> Vec<Turn> {
    let mut v = half_turns(TurnAxis::Inner, n_half, 30.0, dwell_s);
    v.push(turn(TurnAxis::Inner, revolutions_deg, 50.0, dwell_s));
    v.push(turn(TurnAxis::Inner, -revolutions_deg, 50.0, dwell_s));
    v
}

/// The default path for the default two-axis table (inner axis at 45 deg
/// between body x and y, z up at zero), after docs/method.md, tuned with the
/// covariance analysis (`station path check`; the variants compared are in
/// `examples/path_tune.rs` prints them). About 27 minutes nominal.
///
/// Why re-mounts: with the outer axis vertical and the inner axis fixed in
/// the body (direction `a`), the gyro error `c (I - a a^T)` (equal scale
/// factors on the two axes across `a`, `M_xy = M_yx = -c a_x a_y`, ...) only
/// ever shows as heading error: turns about `a` do not see it, and turns
/// about the vertical see it along the vertical. No path of table moves
/// alone observes it. Three re-mounts put body x, y and z in turn on the
/// horizontal inner axis (face X up with y along it, Y up with z, Z up with
/// x): multi-revolution turns about each then multiply each axis's scale
/// factor into a tilt on its own. (With the diagonal mount's inner turns
/// instead of the third re-mount, `dk_x` only comes as the difference of
/// the diagonal's and `dk_y`, through `M_xy + M_yx`: 1.4 ppm instead of 0.13
/// at realistic noise.) Turns are half turns (see `half_turns`).
pub fn default_table_path() -> PathConfig {
    // 4.5 revolutions each way: ends upside down, like a half turn.
    table_path(25.0, 1620.0, 2, 60.0)
}

/// The certification-grade variant (`path.preset = "long"`): the same
/// layout with fewer, longer dwells and 10.5 revolutions, about 80 minutes.
/// Gyro bias is bounded by angle random walk over the path length; this
/// path halves the default's bias sigma (see README for the figures).
pub fn long_table_path() -> PathConfig {
    let mut p = table_path(150.0, 3780.0, 1, 120.0);
    p.name = "long five-step table path (two-axis table, three re-mounts, certification grade)".into();
    p
}

/// The default table path's layout with its timing as parameters (for
/// tuning with the covariance analysis): `dwell` after every turn, `revs`
/// degrees for the multi-revolution turns, `n_half` half turns each way per
/// axis, `align_s` still at the start.
pub fn table_path(dwell: f64, revs: f64, n_half: usize, align_s: f64) -> PathConfig {
    use BodyAxis::{PlusX, PlusY, PlusZ};
    use TurnAxis::Outer;
    let vertical = || half_turns(Outer, n_half.max(1), 30.0, dwell);
    let horizontal = || horizontal_turns(n_half.max(1), revs, dwell);
    PathConfig {
        name: "five-step table path (two-axis table, three re-mounts)".into(),
        align_s,
        steps: vec![
            table_step(
                "1: Z up, half turns about the vertical Z (two-position alignment)",
                0.0,
                0.0,
                dwell,
                vertical(),
            ),
            table_step(
                "2: inner at 90 deg (the x-y diagonal up), half turns about the vertical",
                90.0,
                0.0,
                dwell,
                vertical(),
            ),
            remount_step(
                "3: re-mount X up (body y on the inner axis), half turns about the vertical X, then about y",
                PlusX,
                PlusY,
                dwell,
                [vertical(), horizontal()].concat(),
            ),
            remount_step(
                "4: re-mount Y up (body z on the inner axis), half turns about the vertical Y, then about z",
                PlusY,
                PlusZ,
                dwell,
                [vertical(), horizontal()].concat(),
            ),
            remount_step(
                "5: re-mount Z up (body x on the inner axis), half turns about the vertical Z, then about x",
                PlusZ,
                PlusX,
                dwell,
                [vertical(), horizontal()].concat(),
            ),
        ],
    }
}

/// The paper's six-step path (`path.preset = "paper"`; /work/shared
/// METHOD.md "The six-step path", docs/method.md) on the two-axis table.
/// The paper's words: step 1, Z up, rotations about Z including 180 degree
/// turns (a two-position alignment: eps_x, eps_y, M_xz, M_yz); steps 2-3,
/// X up then Y up, rotations about the vertical (M_xy, M_zy, M_yx, M_zx,
/// eps_z); steps 4-6, large rotations about each axis (dk_x, dk_y, dk_z).
/// The two-axis table has one horizontal axis, the inner, fixed in the
/// body: X up and Y up are operator re-mounts, and each of steps 4-6 lays
/// its body axis along the inner axis for multi-revolution turns about it.
/// Step 4 turns about z, which step 3's mount already has on the inner
/// axis, so the path needs four re-mounts, not five. The paper gives no
/// timing: half turns and dwells as the default path's (25 s), 4.5
/// revolutions each way at 50 deg/s.
pub fn paper_table_path() -> PathConfig {
    use BodyAxis::{PlusX, PlusY, PlusZ};
    use TurnAxis::{Inner, Outer};
    let dwell = 25.0;
    let vertical = || half_turns(Outer, 2, 30.0, dwell);
    let large = || vec![turn(Inner, 1620.0, 50.0, dwell), turn(Inner, -1620.0, 50.0, dwell)];
    PathConfig {
        name: "the paper's six-step path (two-axis table, four re-mounts)".into(),
        align_s: 60.0,
        steps: vec![
            table_step(
                "1: Z up, rotations about Z with 180 deg turns (two-position alignment)",
                0.0,
                0.0,
                dwell,
                vertical(),
            ),
            remount_step(
                "2: re-mount X up (body y on the inner axis), rotations about the vertical X",
                PlusX,
                PlusY,
                dwell,
                vertical(),
            ),
            remount_step(
                "3: re-mount Y up (body z on the inner axis), rotations about the vertical Y",
                PlusY,
                PlusZ,
                dwell,
                vertical(),
            ),
            table_step("4: large rotations about z (on the inner axis since step 3)", 0.0, 0.0, dwell, large()),
            remount_step(
                "5: re-mount Z up (body x on the inner axis), large rotations about x",
                PlusZ,
                PlusX,
                dwell,
                large(),
            ),
            remount_step(
                "6: re-mount X up (body y on the inner axis), large rotations about y",
                PlusX,
                PlusY,
                dwell,
                large(),
            ),
        ],
    }
}

fn operator_step(name: &str, up: BodyAxis, turns: Vec<Turn>) -> Step {
    Step {
        name: name.into(),
        inner_deg: None,
        outer_deg: None,
        up: Some(up),
        inner_axis: None,
        mark_axis: None,
        settle_s: 40.0,
        turns,
    }
}

/// The field variant: an operator turns the unit by hand on a leveled base,
/// face by face, with a half turn each way about the vertical at a hand's
/// pace. Every face goes up once and down once: each re-orientation is a
/// quarter turn about a horizontal axis, the only horizontal rotation an
/// operator gives, and the six faces make those about every body axis in
/// both senses. Predicted 1-sigma (`station path check` with `table.kind =
/// "none"`), realistic noise: scale factor 2.8-3.1 ppm, misalignment 0.20
/// arcsec, bias 0.006-0.008 deg/h, in about 18 minutes (with faces X, Y, Z
/// up twice instead: 3.2-3.5 ppm, 0.23 arcsec).
pub fn default_operator_path() -> PathConfig {
    use BodyAxis::{MinusX, MinusY, MinusZ, PlusX, PlusY, PlusZ};
    use TurnAxis::Vertical;
    let turns = || vec![turn(Vertical, 180.0, 30.0, 40.0), turn(Vertical, -180.0, 30.0, 40.0)];
    PathConfig {
        name: "six-face operator path (operator, leveled base)".into(),
        align_s: 120.0,
        steps: vec![
            operator_step("1: Z up, turns about the vertical", PlusZ, turns()),
            operator_step("2: X up, turns about the vertical", PlusX, turns()),
            operator_step("3: Y up, turns about the vertical", PlusY, turns()),
            operator_step("4: Z down, turns about the vertical", MinusZ, turns()),
            operator_step("5: X down, turns about the vertical", MinusX, turns()),
            operator_step("6: Y down, turns about the vertical", MinusY, turns()),
        ],
    }
}

/// The field path for the extended model (issue 13): an operator on a
/// leveled base puts every face up three times, 18 faces in about 22
/// minutes, each with a named body axis at the base's reference mark.
/// Why this shape (docs/method.md, "Why the field path's gyro `M_yx`,
/// `M_zx`, `M_zy` are wider"): a half turn about the vertical only sees
/// each gyro misalignment relative to the accelerometer misalignment of
/// the same pair (`M_yx - Ma_yx`, ...), which is all a perfect-
/// accelerometer unit needs but leaves the extended model their sum; the
/// sum shows only in rotations about a horizontal axis, here the face
/// changes. So: a half turn about the vertical on five of the first six
/// faces (not -X), enough for the misalignments without an accelerometer
/// partner (`M_xy M_xz M_yz`), then each face followed by its opposite,
/// twice round. The marks make each face change the rotation planned:
/// Z faces with body y at the mark, X faces y, Y faces x, so that a flip
/// is a half turn about body y (Z, X faces) or x (Y faces). Without marks
/// the operator's heading is random and the face changes are rotations
/// about random axes: there the worst gyro ratio over 10 seeds was 1.55.
/// Simulated (`cargo run --release --example field_path_search -- --sim 10
/// flips`, realistic noise, the issue's unit): every gyro 1-sigma within
/// 1.23x of the same path's `paper21` figure for a unit with perfect
/// accelerometers, on every seed; predicted (`station path check`) 1.23x.
pub fn operator_flip_path() -> PathConfig {
    use BodyAxis::{MinusX, MinusY, MinusZ, PlusX, PlusY, PlusZ};
    let half = || vec![turn(TurnAxis::Vertical, 180.0, 30.0, 40.0)];
    let mark = |up: BodyAxis| match up {
        PlusZ | MinusZ | PlusX | MinusX => PlusY,
        PlusY | MinusY => PlusX,
    };
    let face = |name: String, up: BodyAxis, turns| Step {
        settle_s: 25.0,
        mark_axis: Some(mark(up)),
        ..operator_step(&format!("{name}, {} axis at the mark", mark(up).name()), up, turns)
    };
    let mut steps = vec![
        face("1: Z up, a half turn about the vertical".into(), PlusZ, half()),
        face("2: Z down, a half turn about the vertical".into(), MinusZ, half()),
        face("3: X up, a half turn about the vertical".into(), PlusX, half()),
        face("4: X down".into(), MinusX, vec![]),
        face("5: Y up, a half turn about the vertical".into(), PlusY, half()),
        face("6: Y down, a half turn about the vertical".into(), MinusY, half()),
    ];
    for round in 0..2 {
        for up in [PlusZ, MinusZ, PlusX, MinusX, PlusY, MinusY] {
            let n = steps.len() + 1;
            steps.push(face(format!("{n}: {} up (flips, round {})", up.name(), round + 1), up, vec![]));
        }
    }
    PathConfig { name: "18-face operator path (operator, leveled base, flips)".into(), align_s: 120.0, steps }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_path_is_valid_and_under_30_minutes() {
        let table = TableConfig::default();
        let path = default_table_path();
        let mut c = Checker::new();
        path.check(&mut c, &table);
        assert!(c.issues.is_empty(), "{:?}", c.issues);
        let s = nominal_duration_s(&compile(&path, &table));
        assert!(s < 1800.0, "{s} s");
    }

    #[test]
    fn a_preset_names_a_whole_path_and_refuses_steps_beside_it() {
        let cfg = |text: &str| toml::from_str::<toml::Table>(text).unwrap()["path"].clone().try_into::<PathConfig>();
        assert_eq!(cfg("[path]\npreset = \"long\"").unwrap(), long_table_path());
        assert_eq!(cfg("[path]\npreset = \"field\"").unwrap(), default_operator_path());
        // The honest names give the same paths as the old ones.
        assert_eq!(cfg("[path]\npreset = \"table-5-step-long\"").unwrap(), long_table_path());
        assert_eq!(cfg("[path]\npreset = \"operator-6-face\"").unwrap(), default_operator_path());
        assert_eq!(cfg("[path]\npreset = \"table-5-step\"").unwrap(), default_table_path());
        assert_eq!(cfg("[path]\npreset = \"paper\"").unwrap().steps.len(), 6);
        assert_eq!(PathPreset::by_name("lab").unwrap(), (PathPreset::Lab, Some("lab")));
        assert!(deprecation_warning("lab", PathPreset::Lab).contains("\"table-5-step\""));
        let p = cfg("[path]\nalign_s = 90.0").unwrap();
        assert_eq!((p.align_s, p.steps.len()), (90.0, default_table_path().steps.len()));
        let e = cfg("[path]\npreset = \"lab\"\n[[path.steps]]\nname = \"x\"").unwrap_err();
        assert!(e.to_string().contains("keep one"), "{e}");
        assert!(cfg("[path]\npreset = \"fast\"").is_err());
        // Written out in full, the path reads back as itself.
        let long = long_table_path();
        let text = toml::to_string(&long).unwrap();
        assert_eq!(toml::from_str::<PathConfig>(&text).unwrap(), long);
    }

    #[test]
    fn a_mark_axis_is_horizontal_on_an_operator_face() {
        let operator = TableConfig { kind: TableKind::None, ..TableConfig::default() };
        let issues = |path: &PathConfig, table: &TableConfig| {
            let mut c = Checker::new();
            path.check(&mut c, table);
            c.issues.iter().map(|i| i.to_string()).collect::<Vec<_>>()
        };
        let flips = operator_flip_path();
        assert!(issues(&flips, &operator).is_empty(), "{:?}", issues(&flips, &operator));
        assert!(flips.steps.iter().all(|s| s.mark_axis.is_some()));
        let mut vertical = flips.clone();
        vertical.steps[0].mark_axis = vertical.steps[0].up;
        assert!(issues(&vertical, &operator).iter().any(|i| i.contains("mark_axis") && i.contains("not horizontal")));
        let mut on_table = default_table_path();
        on_table.steps[0].mark_axis = Some(BodyAxis::PlusX);
        on_table.steps[0].up = Some(BodyAxis::PlusZ);
        let e = issues(&on_table, &TableConfig::default());
        assert!(e.iter().any(|i| i.contains("mark_axis") && i.contains("inner_axis")), "{e:?}");
    }

    #[test]
    fn a_remount_inner_axis_must_be_horizontal() {
        let table = TableConfig::default();
        let mut path = default_table_path();
        let step = path.steps.iter_mut().find(|s| s.up.is_some()).unwrap();
        step.inner_axis = step.up;
        let mut c = Checker::new();
        path.check(&mut c, &table);
        assert!(c.issues.iter().any(|i| i.to_string().contains("inner_axis")), "{:?}", c.issues);
    }

    #[test]
    fn operator_path_is_valid_without_a_table() {
        let table = TableConfig { kind: TableKind::None, ..TableConfig::default() };
        let mut c = Checker::new();
        default_operator_path().check(&mut c, &table);
        assert!(c.issues.is_empty(), "{:?}", c.issues);
        let mut c = Checker::new();
        default_table_path().check(&mut c, &table);
        assert!(!c.issues.is_empty());
    }
}
