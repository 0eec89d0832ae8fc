//! The page beside the table (`[web]`, docs/web.md): an HTTP server inside
//! `station daemon` and `station run`, the page and its assets compiled in.
//!
//! The page acts through the same [`Hub`] and the same request handler as
//! the control socket (`control::server::handle`): confirming on the page
//! is `station ctl confirm`. Live data goes out as server-sent events
//! (`/api/events`); the history comes from the run store. [`auth`] decides
//! every request before its handler; nothing from a request becomes a
//! path, a shell word or SQL: run ids are numbers, serial numbers pass the
//! serial-number rule, export formats are one of three names.

pub mod auth;
pub mod config;
pub mod live;
mod routes;
mod server;
mod state;

pub use config::WebConfig;
pub use server::{start, WebError, WebServer};
pub use state::WebState;
