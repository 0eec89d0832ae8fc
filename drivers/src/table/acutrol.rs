//! The ACUTROL3000-style dialect of docs/icd.md section 6: the one place that knows
//! the command words and the reply format.

use super::axis::{AxisSel, AxisStatus, Interlock, Mode};
use super::dialect::{Command, Dialect, Reply};
use super::error::TableError;

/// `*IDN?`, `:INTERLOCK:CLOSE 1`, `:DEM:POS 2,90.000000`, ...; replies `OK`,
/// `OK <data>` or `ERR <code> <text>`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Acutrol;

fn sel(s: &AxisSel) -> String {
    match s {
        AxisSel::One(a) => a.number().to_string(),
        AxisSel::All => "ALL".into(),
    }
}

/// Decode the `:STAT?` bit field (docs/icd.md section 6): 0 interlock closed, 1 in position,
/// 2 profile complete, 3 moving, 4 fault latched, 5 at a limit.
pub fn status_from_bits(raw: u32) -> AxisStatus {
    AxisStatus {
        raw,
        interlock_closed: raw & 1 != 0,
        in_position: raw & 2 != 0,
        profile_complete: raw & 4 != 0,
        moving: raw & 8 != 0,
        fault: raw & 16 != 0,
        at_limit: raw & 32 != 0,
    }
}

impl Dialect for Acutrol {
    fn name(&self) -> &'static str {
        "ACUTROL-style (docs/icd.md section 6)"
    }

    fn encode(&self, cmd: &Command) -> String {
        match cmd {
            Command::Identify => "*IDN?".into(),
            Command::InterlockClose(s) => format!(":INTERLOCK:CLOSE {}", sel(s)),
            Command::InterlockOpen(s) => format!(":INTERLOCK:OPEN {}", sel(s)),
            Command::InterlockReset(s) => format!(":INTERLOCK:RESET {}", sel(s)),
            Command::InterlockQuery(a) => format!(":INTERLOCK? {}", a.number()),
            Command::SetMode(s, m) => {
                let m = match m {
                    Mode::Position => "POS",
                    Mode::Rate => "RATE",
                    Mode::Off => "OFF",
                };
                format!(":MODE:{m} {}", sel(s))
            }
            Command::RateLimit(a, v) => format!(":LIM:RATE POS,{},{v:.6}", a.number()),
            Command::AccelLimit(a, v) => format!(":LIM:ACC POS,{},{v:.6}", a.number()),
            Command::DemandPosition(a, v) => format!(":DEM:POS {},{v:.6}", a.number()),
            Command::DemandRate(a, v) => format!(":DEM:RATE {},{v:.6}", a.number()),
            Command::ReadPosition(a) => format!(":READ:POS? {}", a.number()),
            Command::ReadRate(a) => format!(":READ:RATE? {}", a.number()),
            Command::Status(a) => format!(":STAT? {}", a.number()),
        }
    }

    fn decode(&self, cmd: &Command, line: &str) -> Result<Reply, TableError> {
        let line = line.trim();
        let bad = || TableError::BadReply { command: self.encode(cmd), reply: line.chars().take(200).collect() };
        if let Some(rest) = strip_word(line, "ERR") {
            let mut parts = rest.trim().splitn(2, char::is_whitespace);
            let code = parts.next().unwrap_or("").to_string();
            let text = parts.next().unwrap_or("").trim().to_string();
            return Err(TableError::Refused { command: self.encode(cmd), code, text });
        }
        let data = strip_word(line, "OK").ok_or_else(bad)?.trim();
        let number = || data.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(bad);
        match cmd {
            Command::Identify => Ok(Reply::Ident(data.to_string())),
            Command::InterlockQuery(_) => match data.to_ascii_lowercase().as_str() {
                "closed" => Ok(Reply::Interlock(Interlock::Closed)),
                "open" => Ok(Reply::Interlock(Interlock::Open)),
                "fault" => Ok(Reply::Interlock(Interlock::Fault)),
                _ => Err(bad()),
            },
            Command::ReadPosition(_) => Ok(Reply::Degrees(number()?)),
            Command::ReadRate(_) => Ok(Reply::DegreesPerSecond(number()?)),
            Command::Status(_) => data.parse::<u32>().map(|n| Reply::Status(status_from_bits(n))).map_err(|_| bad()),
            _ => Ok(Reply::Ok),
        }
    }
}

/// `word` at the start of `line`, case-insensitive, followed by the end or whitespace.
fn strip_word<'a>(line: &'a str, word: &str) -> Option<&'a str> {
    let head = line.get(..word.len())?;
    if !head.eq_ignore_ascii_case(word) {
        return None;
    }
    let rest = &line[word.len()..];
    (rest.is_empty() || rest.starts_with(char::is_whitespace)).then_some(rest)
}

#[cfg(test)]
mod tests {
    use super::super::Axis;
    use super::*;

    #[test]
    fn spells_the_icd_commands() {
        let d = Acutrol;
        assert_eq!(d.encode(&Command::SetMode(AxisSel::All, Mode::Off)), ":MODE:OFF ALL");
        assert_eq!(d.encode(&Command::DemandPosition(Axis::Outer, 90.0)), ":DEM:POS 2,90.000000");
        assert_eq!(d.encode(&Command::RateLimit(Axis::Inner, 20.0)), ":LIM:RATE POS,1,20.000000");
        assert_eq!(d.encode(&Command::Status(Axis::Inner)), ":STAT? 1");
    }

    #[test]
    fn decodes_replies_and_refusals() {
        let d = Acutrol;
        assert_eq!(d.decode(&Command::Status(Axis::Outer), "OK 7\r\n").unwrap(), Reply::Status(status_from_bits(7)));
        assert!(status_from_bits(7).move_done());
        assert_eq!(d.decode(&Command::ReadPosition(Axis::Outer), "ok 359.5").unwrap(), Reply::Degrees(359.5));
        assert_eq!(
            d.decode(&Command::InterlockQuery(Axis::Outer), "OK Fault").unwrap(),
            Reply::Interlock(Interlock::Fault)
        );
        match d.decode(&Command::InterlockClose(AxisSel::All), "ERR 12 fault latched") {
            Err(TableError::Refused { code, text, .. }) => {
                assert_eq!((code.as_str(), text.as_str()), ("12", "fault latched"))
            }
            other => panic!("{other:?}"),
        }
        for garbage in ["", "OKAY", "OK nan", "OK x", "\u{0}\u{ff}"] {
            assert!(d.decode(&Command::ReadRate(Axis::Outer), garbage).is_err(), "{garbage:?}");
        }
    }
}
