//! `station.toml` on arbitrary UTF-8: parsing, checking and printing never
//! panic; `from_toml_str` agrees with a plain parse plus `check`; a config
//! that parses and checks clean round-trips through `to_toml` unchanged.
//!
//! The round trip prints and re-parses the whole (~10 KB) config, which is
//! most of the cost of an input: printing and the round trip run once per
//! distinct config (keyed on the config's `Debug` text, which tells every
//! f64 apart, NaN and -0.0 included); a config seen before is only checked
//! and compared. A failing input still fails when run alone
//! (`cargo +nightly fuzz run -s none config_parser <file>`).
#![no_main]

use std::collections::HashSet;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::path::Path;
use std::sync::Mutex;

use libfuzzer_sys::fuzz_target;
use station::config::{Config, ConfigError};

fuzz_target!(|text: &str| {
    let path = Path::new("fuzz.toml");
    let loaded = Config::from_toml_str(text, path);
    if let Err(e) = &loaded {
        assert!(!e.to_string().is_empty());
    }
    // The same text as plain TOML, without the range checks.
    let Ok(cfg) = toml::from_str::<Config>(text) else {
        assert!(matches!(loaded, Err(ConfigError::Parse { .. })), "{loaded:?}");
        return;
    };
    let issues = cfg.check();
    for i in &issues {
        assert!(!i.key.is_empty() && !i.reason.is_empty(), "{i:?}");
    }
    let fresh = first_time(&cfg);
    if !issues.is_empty() {
        if fresh {
            let _ = cfg.to_toml();
        }
        match &loaded {
            Err(ConfigError::Invalid { issues: got, .. }) => assert_eq!(got, &issues),
            other => panic!("check found {issues:?} but from_toml_str gave {other:?}"),
        }
        return;
    }
    assert_eq!(loaded.as_ref().ok(), Some(&cfg), "clean config refused: {loaded:?}");
    if !fresh {
        return;
    }
    let printed = cfg.to_toml();
    let back = Config::from_toml_str(&printed, path)
        .unwrap_or_else(|e| panic!("printed config does not parse back: {e}\n--- printed:\n{printed}"));
    assert_eq!(back, cfg, "round trip changed the config\n--- printed:\n{printed}");
    assert_eq!(back.to_toml(), printed);
    assert_eq!(back.digest(), cfg.digest());
});

/// Whether `cfg` has not been seen before in this process.
fn first_time(cfg: &Config) -> bool {
    static SEEN: Mutex<Option<HashSet<(u64, u64)>>> = Mutex::new(None);
    let text = format!("{cfg:?}");
    let key = |salt: u8| {
        let mut h = DefaultHasher::new();
        salt.hash(&mut h);
        text.hash(&mut h);
        h.finish()
    };
    let mut seen = SEEN.lock().unwrap_or_else(|p| p.into_inner());
    let seen = seen.get_or_insert_with(HashSet::new);
    if seen.len() >= 1 << 22 {
        seen.clear();
    }
    seen.insert((key(0), key(1)))
}
