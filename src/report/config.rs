//! `[spec]`: pass/fail limits for the certificate.

use serde::{Deserialize, Serialize};

use crate::config::Checker;

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpecConfig {}

impl SpecConfig {
    pub fn check(&self, _c: &mut Checker) {}
}
