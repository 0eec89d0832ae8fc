//! Control-socket request lines on arbitrary bytes (the server reads them
//! with `from_utf8_lossy`): `parse_request` never panics, explains every
//! refusal, and a request that parses serializes back and parses to the
//! same value.
#![no_main]

use libfuzzer_sys::fuzz_target;
use station::control::parse_request;

fuzz_target!(|data: &[u8]| {
    let line = String::from_utf8_lossy(data);
    match parse_request(&line) {
        Ok(req) => {
            let json = serde_json::to_string(&req).expect("a parsed request serializes");
            let back = parse_request(&json).unwrap_or_else(|e| panic!("{json} does not parse back: {e}"));
            assert_eq!(back, req, "{json}");
            assert_eq!(serde_json::to_string(&back).unwrap(), json);
        }
        Err(msg) => assert!(!msg.is_empty()),
    }
});
