//! `station store migrate`: a station's SQLite history copied into the
//! shared store (the schema itself is `super::schema`).

use super::postgres::PgStore;
use super::sqlite::{Store, RUN_ID_BLOCK};
use super::types::{RunRow, Stage1Row, StoreError};

/// What `station store migrate` did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MigrateReport {
    pub station: String,
    pub station_no: i64,
    /// Runs copied now.
    pub runs_copied: usize,
    /// Runs the shared store had already (an earlier migrate, or delivered).
    pub runs_present: usize,
    pub stage1_copied: usize,
    pub stage1_present: usize,
}

/// The id a run of station number `station_no` gets in the shared store:
/// a run from before the station joined (id below [`RUN_ID_BLOCK`]) moves
/// into the station's block, a run made on the shared store keeps its id.
pub fn fleet_id(station_no: i64, local_id: i64) -> i64 {
    if local_id < RUN_ID_BLOCK {
        station_no * RUN_ID_BLOCK + local_id
    } else {
        local_id
    }
}

/// Copy every run and stage-1 record of `local` (plus `stage1_files`, the
/// records kept as files) into `pg` as station `station_no`. Nothing is
/// changed on the station; running it again copies nothing twice.
pub fn migrate_history(
    local: &Store,
    pg: &PgStore,
    station: &str,
    station_no: i64,
    stage1_files: Vec<Stage1Row>,
) -> Result<MigrateReport, StoreError> {
    let mut report = MigrateReport { station: station.to_string(), station_no, ..Default::default() };
    let rows: Vec<RunRow> = local
        .rows()?
        .into_iter()
        .map(|mut r| {
            r.id = fleet_id(station_no, r.id);
            if r.station.is_empty() {
                r.station = station.to_string();
            }
            r
        })
        .collect();
    for chunk in rows.chunks(200) {
        let copied = pg.insert_runs_if_absent(chunk.to_vec())?;
        report.runs_copied += copied;
        report.runs_present += chunk.len() - copied;
    }
    let mut stage1 = Vec::new();
    let mut serials: Vec<String> = stage1_files.iter().map(|r| r.serial_number.clone()).collect();
    serials.extend(local.stage1_serials()?);
    serials.sort();
    serials.dedup();
    for s in &serials {
        stage1.extend(local.stage1_records(s)?);
    }
    stage1.extend(stage1_files);
    stage1.sort_by(|a, b| (&a.serial_number, &a.id).cmp(&(&b.serial_number, &b.id)));
    stage1.dedup_by(|a, b| a.serial_number == b.serial_number && a.id == b.id);
    let copied = pg.insert_stage1_if_absent(stage1.clone())?;
    report.stage1_copied = copied;
    report.stage1_present = stage1.len() - copied;
    Ok(report)
}
