//! `[sim]`: the simulated unit's true errors and the simulated world.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self { seed: 1 }
    }
}

impl SimConfig {
    /// Range checks; `fail(key, reason)` with the key relative to `[sim]`.
    pub fn check(&self, _fail: &mut dyn FnMut(&str, String)) {}
}
