//! The per-unit stage-1 parameter store: one JSON file per stage-1 result
//! under `store.results_dir/stage1/<serial>/`, named by its id
//! (`<UTC date>-<digest>`), holding the whole stage-1 result file
//! (`accel_stage1` plus the per-position table in `run`).
//!
//! Files, not the run database: a record must outlive a database that is
//! moved aside, and an engineer can inspect, copy or retire one (move it
//! out of the directory) with ordinary tools. The newest record (by its
//! stored date, then its id) is the one stage 2 applies; every stage-2
//! result says which in `run.stage1_applied`.
//!
//! The caller supplies the date (this module has no clock), so that the
//! stage-1 code stays free of the wall clock.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::result::{AccelStage1Result, CalibrationResult};

#[derive(Debug, thiserror::Error)]
pub enum Stage1StoreError {
    #[error("{0}: it cannot name a stage-1 record directory; fix imu.serial_number or --serial")]
    BadSerial(#[source] crate::result::UnitNameError),
    #[error("stage-1 store {path}: {source}; check store.results_dir and its permissions")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("stage-1 record {path} cannot be read ({reason}); move it out of {dir} (the next newest record is then used) or run stage 1 again")]
    Bad { path: PathBuf, dir: PathBuf, reason: String },
    #[error("the result to store has no accel_stage1 block (not a stage-1 result)")]
    NotStage1,
}

/// One stored stage-1 record.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage1Record {
    /// `<date compact>-<first 12 hex digits of the result's SHA-256>`.
    pub id: String,
    /// RFC 3339 UTC, when stage 1 was stored.
    pub date: String,
    pub path: PathBuf,
    pub result: CalibrationResult,
}

/// What a stage-2 result records in `run.stage1_applied`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stage1Applied {
    pub id: String,
    pub date: String,
    pub path: String,
    pub serial_number: String,
}

impl Stage1Record {
    pub fn params(&self) -> &AccelStage1Result {
        // Loading checks the block is there.
        self.result.accel_stage1.as_ref().expect("a loaded stage-1 record has accel_stage1")
    }

    /// The record's 1-sigma of the accelerometer scale factor (ppm) and
    /// misalignment (arcsec): the parameters stage 2 applies but does not
    /// estimate, whose uncertainty it adds to its own (consider analysis),
    /// in the order of `engine::filter::model::CONSIDER_NAMES`.
    pub fn consider_sigmas(&self) -> [f64; crate::engine::filter::model::NC] {
        crate::engine::stage1_consider_sigmas(self.params())
    }

    pub fn applied(&self) -> Stage1Applied {
        Stage1Applied {
            id: self.id.clone(),
            date: self.date.clone(),
            path: self.path.display().to_string(),
            serial_number: self.result.imu.serial_number.clone(),
        }
    }

    /// Record in a stage-2 result which stage-1 parameters it applied.
    pub fn mark_applied(&self, stage2: &mut CalibrationResult) {
        stage2.run.insert("stage1_applied".into(), serde_json::to_value(self.applied()).unwrap_or_default());
    }

    /// One line for the operator: which record, from when.
    pub fn describe(&self) -> String {
        format!("stage-1 record {} of {} ({})", self.id, self.date, self.path.display())
    }
}

/// The directory of one unit's records.
pub fn unit_dir(results_dir: &Path, serial: &str) -> Result<PathBuf, Stage1StoreError> {
    crate::result::check_serial_number(serial).map_err(Stage1StoreError::BadSerial)?;
    Ok(results_dir.join("stage1").join(serial))
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Stage1StoreError + '_ {
    move |source| Stage1StoreError::Io { path: path.to_path_buf(), source }
}

/// Store a stage-1 result for its unit (`result.imu.serial_number`), dated
/// `date` (RFC 3339 UTC). Written to a temporary file and renamed, so a
/// crash never leaves half a record to be loaded.
pub fn save(results_dir: &Path, result: &CalibrationResult, date: &str) -> Result<Stage1Record, Stage1StoreError> {
    if result.accel_stage1.is_none() {
        return Err(Stage1StoreError::NotStage1);
    }
    let dir = unit_dir(results_dir, &result.imu.serial_number)?;
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let mut result = result.clone();
    let body = result.to_json_pretty();
    let digest: String = {
        use sha2::{Digest, Sha256};
        Sha256::digest(body.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
    };
    let compact: String = date.chars().filter(|c| c.is_ascii_alphanumeric()).collect();
    let id = format!("{compact}-{}", &digest[..12]);
    result.run.insert("stage1_record".into(), serde_json::json!({ "id": id, "date": date }));
    let path = dir.join(format!("{id}.json"));
    station_drivers::atomic::write_atomically(&path, result.to_json_pretty().as_bytes()).map_err(io(&path))?;
    tracing::info!(serial = %result.imu.serial_number, id, path = %path.display(), "stage-1 parameters stored");
    Ok(Stage1Record { id, date: date.to_string(), path, result })
}

/// Read one record file of the store (its directory names its unit).
pub fn load(path: &Path) -> Result<Stage1Record, Stage1StoreError> {
    load_checked(path, true)
}

/// A record file named by the user (`station replay --stage1 FILE`), from
/// anywhere: it must be unit `serial`'s.
pub fn load_for_unit(path: &Path, serial: &str) -> Result<Stage1Record, Stage1StoreError> {
    let rec = load_checked(path, false)?;
    if rec.result.imu.serial_number != serial {
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        return Err(Stage1StoreError::Bad {
            path: path.to_path_buf(),
            dir,
            reason: format!(
                "it is unit {}'s, and the capture is unit {serial}'s",
                crate::cli::printable(&rec.result.imu.serial_number)
            ),
        });
    }
    Ok(rec)
}

fn load_checked(path: &Path, in_store: bool) -> Result<Stage1Record, Stage1StoreError> {
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let bad = |reason: String| Stage1StoreError::Bad { path: path.to_path_buf(), dir: dir.clone(), reason };
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let result: CalibrationResult = serde_json::from_str(&text).map_err(|e| bad(format!("not a result file: {e}")))?;
    let Some(a) = &result.accel_stage1 else {
        return Err(bad("it has no accel_stage1 block".into()));
    };
    let finite =
        a.bias_m_s2.iter().chain(&a.scale_factor_ppm).chain(&a.misalignment_arcsec.to_array()).all(|v| v.is_finite());
    if !finite {
        return Err(bad("its stage-1 parameters are not all finite".into()));
    }
    let rec = result.run.get("stage1_record");
    let field = |k: &str| rec.and_then(|r| r.get(k)).and_then(|v| v.as_str()).map(str::to_string);
    let (Some(id), Some(date)) = (field("id"), field("date")) else {
        return Err(bad("it has no run.stage1_record {id, date}".into()));
    };
    if in_store && dir.file_name().is_some_and(|d| d != result.imu.serial_number.as_str()) {
        return Err(bad(format!("it is unit {}'s, not this directory's", result.imu.serial_number)));
    }
    Ok(Stage1Record { id, date, path: path.to_path_buf(), result })
}

/// Every record of a unit, oldest first (by date, then id).
pub fn list(results_dir: &Path, serial: &str) -> Result<Vec<Stage1Record>, Stage1StoreError> {
    let dir = unit_dir(results_dir, serial)?;
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Stage1StoreError::Io { path: dir, source: e }),
    };
    let mut paths = Vec::new();
    for e in entries {
        let p = e.map_err(io(&dir))?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.ends_with(".json") && !name.starts_with('.') {
            paths.push(p);
        }
    }
    let mut v = paths.iter().map(|p| load(p)).collect::<Result<Vec<_>, _>>()?;
    v.sort_by(|a, b| (&a.date, &a.id).cmp(&(&b.date, &b.id)));
    Ok(v)
}

/// The record stage 2 applies to this unit: the newest, or none.
pub fn newest(results_dir: &Path, serial: &str) -> Result<Option<Stage1Record>, Stage1StoreError> {
    Ok(list(results_dir, serial)?.pop())
}

/// For a stage-2 run or replay: the newest stored record of `serial`
/// (logged), or none (logged as a warning: stage 2 then treats the
/// accelerometers as perfect apart from the turn-on bias it estimates).
pub fn for_stage2(cfg: &crate::config::Config, serial: &str) -> Result<Option<Stage1Record>, Stage1StoreError> {
    let r = newest(&cfg.store.results_dir, serial)?;
    match &r {
        Some(rec) => tracing::info!(serial, "applying {}", rec.describe()),
        None => tracing::warn!(
            serial,
            dir = %cfg.store.results_dir.join("stage1").join(serial).display(),
            "no stage-1 record for this unit: stage 2 runs without stage-1 accelerometer compensation (run `station run --stage accel` first)"
        ),
    }
    Ok(r)
}

/// A record as the run store keeps it (the shared store of a fleet, where
/// stage 2 on any station finds it).
pub fn to_row(rec: &Stage1Record, station: &str) -> crate::store::Stage1Row {
    crate::store::Stage1Row {
        serial_number: rec.result.imu.serial_number.clone(),
        id: rec.id.clone(),
        date: rec.date.clone(),
        station: station.to_string(),
        result_json: rec.result.to_json_pretty(),
    }
}

/// A record read back from the run store, checked as a file would be.
pub fn from_row(row: &crate::store::Stage1Row) -> Result<Stage1Record, Stage1StoreError> {
    // Where it came from, for `describe` and `run.stage1_applied.path`.
    let path = PathBuf::from(format!("store:{}/{}/{}", row.station, row.serial_number, row.id));
    let bad = |reason: String| Stage1StoreError::Bad {
        path: path.clone(),
        dir: PathBuf::from(format!("the store's stage-1 records of {}", row.serial_number)),
        reason,
    };
    let result: CalibrationResult =
        serde_json::from_str(&row.result_json).map_err(|e| bad(format!("not a result file: {e}")))?;
    let Some(a) = &result.accel_stage1 else {
        return Err(bad("it has no accel_stage1 block".into()));
    };
    let finite =
        a.bias_m_s2.iter().chain(&a.scale_factor_ppm).chain(&a.misalignment_arcsec.to_array()).all(|v| v.is_finite());
    if !finite {
        return Err(bad("its stage-1 parameters are not all finite".into()));
    }
    if result.imu.serial_number != row.serial_number {
        return Err(bad(format!("it is unit {}'s", crate::cli::printable(&result.imu.serial_number))));
    }
    Ok(Stage1Record { id: row.id.clone(), date: row.date.clone(), path, result })
}

/// [`for_stage2`] for a station on its store: on a shared store the newest
/// record of the unit from any station; with the server away, the newest
/// this station knows (its files), said in the log. On SQLite, the files.
pub fn for_stage2_from(
    cfg: &crate::config::Config,
    store: &dyn crate::store::RunStore,
    serial: &str,
) -> Result<Option<Stage1Record>, Stage1StoreError> {
    if cfg.store.kind != crate::config::StoreKind::Postgres {
        return for_stage2(cfg, serial);
    }
    crate::result::check_serial_number(serial).map_err(Stage1StoreError::BadSerial)?;
    match store.stage1_records(serial) {
        Ok(rows) => {
            let newest = match rows.last() {
                Some(row) => Some(from_row(row)?),
                None => None,
            };
            match &newest {
                Some(rec) => tracing::info!(serial, "applying {} (shared store)", rec.describe()),
                None => tracing::warn!(
                    serial,
                    "no stage-1 record for this unit in the shared store: stage 2 runs without stage-1 accelerometer compensation (run `station run --stage accel` first)"
                ),
            }
            Ok(newest)
        }
        Err(e) => {
            tracing::warn!(
                serial,
                "the shared store cannot be asked for the unit's stage-1 record ({e}); using this station's own"
            );
            for_stage2(cfg, serial)
        }
    }
}
