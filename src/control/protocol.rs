//! The protocol's messages: requests, replies and events, and the parser of a
//! request line (docs/control-protocol.md).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::result::CalibrationResult;

/// The longest request line accepted (bytes).
pub const MAX_LINE: usize = 64 * 1024;

/// The protocol's version: the major changes when an old client could
/// misread a message, the minor when something is added.
pub const PROTO_MAJOR: u32 = 1;
pub const PROTO_MINOR: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "class", rename_all = "snake_case")]
pub enum Request {
    Status,
    /// The full result of the last run (`status` carries only its outcome).
    Result {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        run: Option<i64>,
    },
    Watch,
    Start(StartRequest),
    Confirm,
    Abort {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
}

/// The unit under test; missing fields come from `[imu]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UnitRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial_number: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Stage 2: the gyros (and accel turn-on bias), absorbers fitted.
    Gyro,
    /// Stage 1: the accelerometers, multi-position.
    Accel,
    /// The navigation acceptance test of the newest stage-2 compensation:
    /// a static capture, no motion (docs/verify.md).
    Verify,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Gyro => "gyro",
            Stage::Accel => "accel",
            Stage::Verify => "verify",
        }
    }
}

/// Who turns the unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// The rate table does everything.
    Table,
    /// No table: an operator on a leveled base, prompted step by step.
    Operator,
    /// A single-axis table, with operator re-mounts between steps.
    Mixed,
}

impl RunMode {
    pub fn name(self) -> &'static str {
        match self {
            RunMode::Table => "table",
            RunMode::Operator => "operator",
            RunMode::Mixed => "mixed",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartRequest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<UnitRequest>,
    pub stage: Stage,
    /// Default: from `table.kind` (none = operator) and the path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<RunMode>,
    /// Who runs it: recorded in the result (`run.operator`) and on the certificate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator: Option<String>,
}

/// Replies and events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "class", rename_all = "snake_case")]
pub enum Message {
    /// Sent once on connect.
    Version(Version),
    Status(Box<Status>),
    Prompt(Prompt),
    Progress(Progress),
    Estimate(Estimate),
    Result(RunResult),
    /// Something the operator should know; the run carries on (a recovery,
    /// a repeated turn, a re-measured position).
    Warning(ErrorMsg),
    /// A request that failed, or a run that cannot go on.
    Error(ErrorMsg),
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Version {
    /// The station's release (its Cargo version).
    pub release: String,
    pub proto_major: u32,
    pub proto_minor: u32,
}

impl Version {
    pub fn current() -> Self {
        Self { release: env!("CARGO_PKG_VERSION").into(), proto_major: PROTO_MAJOR, proto_minor: PROTO_MINOR }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum State {
    #[default]
    Idle,
    /// Connecting to the IMU and table.
    Starting,
    Running,
    /// A prompt waits for the operator's confirm.
    WaitingConfirm,
    /// The path is done; the second pass over the capture is running.
    Finishing,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Status {
    pub state: State,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial_number: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<RunMode>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<Progress>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prompt: Option<Prompt>,
    /// The last run's outcome (without its result: ask `result` for that).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last: Option<RunResult>,
    /// The run store: its kind, and on a shared store the local queue and
    /// why the server is away (docs/store.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub store: Option<crate::store::StoreHealth>,
}

/// An instruction for the operator (or, in table mode, what the table is doing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prompt {
    pub run: i64,
    pub id: u64,
    pub step: usize,
    pub text: String,
    /// The operator must `confirm` once done.
    pub confirm: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_deg_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Progress {
    pub run: i64,
    /// 0-based step index (the alignment dwell counts as before step 0).
    pub step: usize,
    pub steps: usize,
    pub step_name: String,
    /// What the executor is doing now: "dwell 40 s", "turn outer +180 deg", ...
    pub activity: String,
    /// 0..1 of the path's nominal duration.
    pub fraction: f64,
    /// IMU time since the start of the run.
    pub elapsed_s: f64,
    /// Nominal IMU time left.
    pub remaining_s: f64,
    pub samples: u64,
    pub lost_samples: u64,
}

/// The current estimate with 1-sigma, about once per second of IMU time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub run: i64,
    pub t_s: f64,
    /// Shared, not copied: the broadcast to every watcher clones the
    /// message, and an estimate is as large as a result.
    pub estimate: Arc<CalibrationResult>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub run: i64,
    /// completed | failed | aborted | interrupted
    pub status: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result_path: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_path: Option<String>,
    /// A completed run out of its `[spec]`: each failing parameter and why.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spec_failures: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    /// Shared, not copied: every watcher and the hub hold the same one
    /// (a result is a few hundred KB; 50 watchers each cloning it was most
    /// of the daemon's memory after a run).
    pub result: Option<Arc<CalibrationResult>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorMsg {
    pub message: String,
}

impl Message {
    pub fn error(message: impl Into<String>) -> Self {
        Message::Error(ErrorMsg { message: message.into() })
    }

    pub fn warning(message: impl Into<String>) -> Self {
        Message::Warning(ErrorMsg { message: message.into() })
    }

    /// One line of the protocol, with its newline.
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).unwrap_or_else(|e| {
            format!(r#"{{"class":"error","message":"cannot encode a message: {}"}}"#, e.to_string().replace('"', "'"))
        });
        s.push('\n');
        s
    }
}

/// A request line refused; its text is what the client is told.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error("not JSON ({0}); send one JSON object per line")]
    NotJson(#[source] serde_json::Error),
    #[error("every request needs a \"class\": status, result, watch, start, confirm or abort")]
    NoClass,
    #[error("bad \"{class}\" request: {source}")]
    Bad { class: String, source: serde_json::Error },
}

/// Parse one request line.
pub fn parse_request(line: &str) -> Result<Request, RequestError> {
    let v: serde_json::Value = serde_json::from_str(line).map_err(RequestError::NotJson)?;
    let class = v.get("class").and_then(|c| c.as_str()).map(str::to_string);
    match class {
        None => Err(RequestError::NoClass),
        Some(class) => serde_json::from_value(v).map_err(|source| RequestError::Bad { class, source }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_and_garbage_is_explained() {
        assert_eq!(parse_request(r#"{"class":"status"}"#).unwrap(), Request::Status);
        assert_eq!(
            parse_request(r#"{"class":"start","stage":"gyro","unit":{"serial_number":"SN9"}}"#).unwrap(),
            Request::Start(StartRequest {
                unit: Some(UnitRequest { model: None, serial_number: Some("SN9".into()) }),
                stage: Stage::Gyro,
                mode: None,
                operator: None
            })
        );
        assert!(parse_request("{").unwrap_err().to_string().contains("not JSON"));
        assert!(parse_request(r#"{"stage":"gyro"}"#).unwrap_err().to_string().contains("class"));
        assert!(parse_request(r#"{"class":"launch"}"#).unwrap_err().to_string().contains("launch"));
        assert!(parse_request(r#"{"class":"start","stage":"both"}"#).is_err());
        assert!(parse_request(r#"[1,2]"#).is_err());
    }

    #[test]
    fn unknown_fields_are_ignored_unknown_classes_are_not() {
        // A newer client's extra fields reach an older station unharmed.
        assert_eq!(parse_request(r#"{"class":"status","verbose":true}"#).unwrap(), Request::Status);
        assert_eq!(
            parse_request(r#"{"class":"start","stage":"accel","priority":3,"unit":{"serial_number":"A1","lot":"x"}}"#)
                .unwrap(),
            Request::Start(StartRequest {
                unit: Some(UnitRequest { model: None, serial_number: Some("A1".into()) }),
                stage: Stage::Accel,
                mode: None,
                operator: None
            })
        );
        assert_eq!(parse_request(r#"{"class":"result","run":4}"#).unwrap(), Request::Result { run: Some(4) });
        assert!(parse_request(r#"{"class":"poll"}"#).unwrap_err().to_string().contains("poll"));
    }

    #[test]
    fn messages_carry_their_class() {
        let line = Message::error("x").to_line();
        assert!(line.ends_with('\n'));
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["class"], "error");
        let v: serde_json::Value = serde_json::from_str(&Message::Status(Box::default()).to_line()).unwrap();
        assert_eq!(v["class"], "status");
        assert_eq!(v["state"], "idle");
    }
}
