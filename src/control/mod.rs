//! The control socket: newline-delimited JSON on a Unix socket, every object
//! tagged with a `class` (like gpsd's protocol).
//!
//! On connect the station sends a `version` object (release and protocol
//! version). Requests: `status`, `result` {run?} (the last run's full
//! result), `watch` (then a stream of events), `start` {unit?, stage,
//! mode?}, `confirm`, `abort` {reason?}. Replies and events: `version`,
//! `status`, `prompt`, `progress`, `estimate`, `result`, `warning`, `error`.
//! A request that cannot be parsed gets an `error` object; the connection
//! and any run carry on. Unknown fields in a request are ignored (a newer
//! client talks to an older station); an unknown class is an error.
//! docs/control-protocol.md is the reference.

pub mod client;
pub mod hub;
mod protocol;
pub mod server;

pub use hub::{Hub, HubError};
pub use protocol::{
    parse_request, ErrorMsg, Estimate, Message, Progress, Prompt, Request, RequestError, RunMode, RunResult, Stage,
    StartRequest, State, Status, UnitRequest, Version, MAX_LINE, PROTO_MAJOR, PROTO_MINOR,
};
