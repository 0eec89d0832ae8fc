//! `[stage1]`: the multi-position test.

use serde::{Deserialize, Serialize};

use crate::config::Checker;

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Stage1Config {}

impl Stage1Config {
    pub fn check(&self, _c: &mut Checker) {}
}
