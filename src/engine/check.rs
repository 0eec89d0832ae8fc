//! Config validation: a key at fault and why ([`ConfigIssue`]), collected
//! under full dotted key names by [`Checker`]. A leaf: it imports nothing
//! from the crate, so every section's owner (the engine included) can check
//! its own keys without importing the config that assembles them.

use std::fmt;

/// One thing wrong with a config: the key at fault and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigIssue {
    pub key: String,
    pub reason: String,
}

impl fmt::Display for ConfigIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.reason)
    }
}

/// Collects range-check failures, each under its full dotted key name.
#[derive(Debug, Default)]
pub struct Checker {
    prefix: Vec<String>,
    pub issues: Vec<ConfigIssue>,
}

impl Checker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Check the keys of a nested section: `c.section("imu", |c| ...)`.
    pub fn section(&mut self, name: &str, f: impl FnOnce(&mut Self)) {
        self.prefix.push(name.to_string());
        f(self);
        self.prefix.pop();
    }

    pub fn key_name(&self, key: &str) -> String {
        let mut k = self.prefix.join(".");
        if !k.is_empty() && !key.is_empty() {
            k.push('.');
        }
        k.push_str(key);
        k
    }

    pub fn fail(&mut self, key: &str, reason: impl Into<String>) {
        let key = self.key_name(key);
        self.issues.push(ConfigIssue { key, reason: reason.into() });
    }

    /// `value` must be finite and within `[lo, hi]`.
    pub fn range(&mut self, key: &str, value: f64, lo: f64, hi: f64, unit: &str) {
        if !value.is_finite() || value < lo || value > hi {
            self.fail(key, format!("{value} is out of range: expected {lo} to {hi} {unit}"));
        }
    }

    pub fn range3(&mut self, key: &str, values: [f64; 3], lo: f64, hi: f64, unit: &str) {
        for (i, v) in values.iter().enumerate() {
            self.range(&format!("{key}[{i}]"), *v, lo, hi, unit);
        }
    }

    pub fn non_empty(&mut self, key: &str, value: &str) {
        if value.trim().is_empty() {
            self.fail(key, "must not be empty");
        }
    }
}
