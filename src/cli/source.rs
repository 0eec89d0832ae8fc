//! Where a report or an export gets its result: a result file, or a run in
//! the store. Shared by `station report`, `station results` and the web
//! page; it imports neither of the first two (they both import it).

use std::path::Path;

use anyhow::Context;

use crate::config::Config;
use crate::report::{RunMeta, SpecConfig};
use crate::result::CalibrationResult;

/// Read a result file (docs/icd.md section 5).
pub fn read_result(path: &Path) -> anyhow::Result<CalibrationResult> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read result file {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| {
        format!("{} is not a station result file (docs/icd.md section 5, schema station.result/1)", path.display())
    })
}

/// A result to report on or export: a file, or a run in the store.
pub struct Source {
    pub result: CalibrationResult,
    pub meta: RunMeta,
    /// The spec limits: from `--spec FILE` when given, else the run's config
    /// snapshot in the store, else the station's config.
    pub spec: SpecConfig,
    /// For the default output directory.
    pub name: String,
    /// The newest stored verification of this calibration (`station run
    /// --stage verify`): the certificate's Verification section.
    pub verification: Option<crate::verify::station::StoredVerification>,
}

/// `--spec FILE`: the `[spec]` of that config file, to judge a run by in
/// place of its own snapshot's (None without the flag).
pub fn load_spec(file: Option<&Path>) -> anyhow::Result<Option<SpecConfig>> {
    let Some(file) = file else { return Ok(None) };
    let cfg = Config::load(file).with_context(|| format!("--spec {}", file.display()))?;
    Ok(Some(cfg.spec))
}

/// `run` is a result file path or a run id from the store (`cfg.store.database`);
/// `spec` (from `--spec`) replaces the limits the run would be judged by.
pub fn resolve(run: &str, cfg: &Config, spec: Option<&SpecConfig>) -> anyhow::Result<Source> {
    let p = Path::new(run);
    if p.is_file() {
        let result = read_result(p)?;
        let mut meta = RunMeta::default();
        meta.push("Result file", p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let name = p.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "result".into());
        store_queued_note(&result, &mut meta);
        let spec = spec.unwrap_or(&cfg.spec).clone();
        return Ok(Source { result, meta, spec, name, verification: None });
    }
    let Ok(id) = run.parse::<i64>() else {
        anyhow::bail!("'{run}' is neither a result file nor a run id (see `station results list`)");
    };
    let store = open_history(cfg, "pass a result file instead")?;
    source_in(&*store, id, spec, &cfg.spec)
}

/// Run `id` of `store` as a report's source, with its verification: a
/// stage-2 run gets its newest stored verification; a verify run stands for
/// the calibration it verified, with its own verification. Shared by
/// `station report`, `station results export` and the web page.
pub fn source_in<S: crate::store::RunHistory + ?Sized>(
    store: &S,
    id: i64,
    explicit: Option<&SpecConfig>,
    fallback: &SpecConfig,
) -> anyhow::Result<Source> {
    use crate::verify::station::{newest_for, RunVerification, StoredVerification, STAGE};
    let rec = store.get(id)?;
    if rec.summary.stage == STAGE {
        let v = rec
            .result
            .as_ref()
            .and_then(|v| serde_json::from_value::<CalibrationResult>(v.clone()).ok())
            .and_then(|r| RunVerification::of_result(&r))
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "run {id} is a verification that stored none ({}): nothing to report; run `station run --stage verify` again",
                    rec.status()
                )
            })?;
        let verified = store
            .get(v.verified.run)
            .with_context(|| format!("run {id} verified run {}, which is not in the store", v.verified.run))?;
        let mut src = source_of_record(verified, explicit, fallback)?;
        src.verification = Some(StoredVerification { run: id, ended: rec.summary.ended.clone(), verification: v });
        return Ok(src);
    }
    let serial = rec.summary.serial_number.clone();
    let gyro = rec.summary.stage == crate::control::Stage::Gyro.name();
    let mut src = source_of_record(rec, explicit, fallback)?;
    if gyro {
        src.verification = newest_for(store, &serial, id)?;
    }
    Ok(src)
}

/// A stored run as a report's source. The spec limits: `explicit` when
/// given, else the run's own config snapshot, else `fallback`. Shared by
/// `station report`, `station results export` and the web page.
pub fn source_of_record(
    rec: crate::store::RunRecord,
    explicit: Option<&SpecConfig>,
    fallback: &SpecConfig,
) -> anyhow::Result<Source> {
    let id = rec.summary.id;
    let Some(value) = rec.result.clone() else {
        anyhow::bail!("run {id} has no result ({}): nothing to report; replay its capture to make one", rec.status());
    };
    let result: CalibrationResult =
        serde_json::from_value(value).with_context(|| format!("run {id}'s stored result is not a station result"))?;
    let spec = match explicit {
        Some(spec) => spec.clone(),
        None => match Config::from_toml_str(&rec.config_toml, Path::new("(the run's config snapshot)")) {
            Ok(c) => c.spec,
            Err(e) => {
                tracing::warn!("run {id}: config snapshot unreadable ({e}); using the current [spec]");
                fallback.clone()
            }
        },
    };
    let s = &rec.summary;
    let mut meta = RunMeta::default();
    meta.push("Run id", s.id.to_string());
    if !s.station.is_empty() {
        meta.push("Station", s.station.clone());
    }
    if let Some(o) = &s.operator {
        meta.push("Operator", o.clone());
    }
    meta.push("Status", rec.status().to_string());
    meta.push("Started", s.started.clone());
    meta.push("Ended", s.ended.clone().unwrap_or_else(|| "-".into()));
    meta.push("Stage", s.stage.clone());
    meta.push("Mode", s.mode.clone());
    meta.push("Config digest (SHA-256)", rec.config_digest.clone());
    if let Some(c) = &rec.capture_path {
        meta.push("Capture", c.display().to_string());
    }
    if let Some(sha) = &rec.capture_sha256 {
        meta.push("Capture SHA-256", format!("{sha} ({} bytes)", rec.capture_size.unwrap_or(0)));
    }
    store_queued_note(&result, &mut meta);
    Ok(Source { result, meta, spec, name: format!("run-{id}"), verification: None })
}

/// The run history of `[store]`: the shared store, or this station's SQLite
/// file (which must exist; `hint` says what to do when it does not).
pub fn open_history(cfg: &Config, hint: &str) -> anyhow::Result<Box<dyn crate::store::RunHistory>> {
    if cfg.store.kind == crate::config::StoreKind::Sqlite && !cfg.store.database.exists() {
        anyhow::bail!("no run history at {} (store.database) yet: {hint}", cfg.store.database.display());
    }
    Ok(crate::store::open_history(cfg)?)
}

/// The certificate says when the shared store was away as the run ended.
fn store_queued_note(result: &CalibrationResult, meta: &mut RunMeta) {
    if let Some(q) = result.run.get("store_queued") {
        let why = q.get("reason").and_then(|v| v.as_str()).unwrap_or("unreachable");
        meta.push(
            "Shared store",
            format!(
                "away when the run ended ({}): the run was kept in the station's local queue and delivered when the server returned",
                crate::cli::printable(why)
            ),
        );
    }
}
