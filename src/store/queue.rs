//! A station on the shared store: every write lands first in the station's
//! own SQLite database together with an outbox entry (one transaction), and
//! a delivery thread takes the outbox to the server in order. An entry is
//! keyed by (station number, outbox sequence); the server records the keys
//! it has applied in the same transaction as the entry, so an entry sent
//! twice (a crash between the server's commit and the local delete, a
//! restart) is applied once. The outbox survives restarts; with the server
//! away it just grows, and `status` and the certificate say so.

use std::path::Path;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use super::postgres::PgStore;
use super::sqlite::{Store, RUN_ID_BLOCK};
use super::types::{
    NewRun, Op, RunHistory, RunRecord, RunStatus, RunStore, RunSummary, Stage1Row, StoreError, StoreHealth,
};
use crate::config::Config;

/// Outbox entries per server transaction.
const BATCH: usize = 200;

struct Shared {
    /// One delivery at a time (the thread, or a caller's `deliver_now`).
    delivering: Mutex<()>,
    last_error: Mutex<Option<String>>,
    /// (work waiting, stop), and its signal.
    wake: Mutex<(bool, bool)>,
    signal: Condvar,
}

pub struct FleetStore {
    local: Store,
    pg: Arc<PgStore>,
    station_no: i64,
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
}

impl Drop for FleetStore {
    fn drop(&mut self) {
        {
            let mut w = self.shared.wake.lock().unwrap_or_else(|e| e.into_inner());
            w.1 = true;
        }
        self.shared.signal.notify_all();
        if let Some(h) = self.worker.take() {
            let _ = h.join();
        }
    }
}

impl FleetStore {
    /// Open station `name`'s local database and the shared store: the
    /// schema migrated and the station registered when the server answers;
    /// when it does not, the station number learnt at an earlier start.
    pub fn open(cfg: &Config, name: &str) -> Result<Self, StoreError> {
        let mut local = Store::open_for_station(&cfg.store.database, name)?;
        let pg = Arc::new(PgStore::from_config(&cfg.store)?);
        let station_no = match register(&local, &pg, name) {
            Ok(no) => no,
            Err(e @ (StoreError::ServerTooNew { .. } | StoreError::NameTaken { .. })) => return Err(e),
            Err(e) => {
                let known = local.meta("station_name")?.filter(|n| n == name);
                match (known, local.meta("station_no")?.and_then(|n| n.parse::<i64>().ok())) {
                    (Some(_), Some(no)) => {
                        tracing::warn!("{e}; calibrating on: what is stored waits in the local queue");
                        no
                    }
                    _ => {
                        return Err(StoreError::NeverRegistered {
                            target: pg.target().to_string(),
                            message: e.to_string(),
                        })
                    }
                }
            }
        };
        local.set_id_base(Some(station_no * RUN_ID_BLOCK));
        let shared = Arc::new(Shared {
            delivering: Mutex::new(()),
            last_error: Mutex::new(None),
            wake: Mutex::new((true, false)),
            signal: Condvar::new(),
        });
        let worker = {
            let thread_local = Store::open_for_station(&cfg.store.database, name)?;
            let (pg, shared) = (pg.clone(), shared.clone());
            let every = Duration::from_secs_f64(cfg.store.retry_interval_s);
            std::thread::Builder::new()
                .name("store-delivery".into())
                .spawn(move || delivery_loop(thread_local, pg, station_no, shared, every))
                .map_err(|e| StoreError::Config(format!("cannot start the store's delivery thread: {e}")))?
        };
        Ok(Self { local, pg, station_no, shared, worker: Some(worker) })
    }

    pub fn station_no(&self) -> i64 {
        self.station_no
    }

    /// The station's own database (its runs and the outbox).
    pub fn local(&self) -> &Store {
        &self.local
    }

    pub fn server(&self) -> &PgStore {
        &self.pg
    }

    /// Deliver the whole outbox now; returns the entries new to the server.
    pub fn deliver_now(&self) -> Result<usize, StoreError> {
        deliver(&self.local, &self.pg, self.station_no, &self.shared)
    }

    fn write<T>(&self, f: impl FnOnce(&Store) -> Result<(T, Op), StoreError>) -> Result<T, StoreError> {
        let v = self.local.transaction(|s| {
            let (v, op) = f(s)?;
            let json = serde_json::to_string(&op)
                .map_err(|e| StoreError::Config(format!("cannot encode an outbox entry: {e}")))?;
            s.push_outbox(&json)?;
            Ok(v)
        })?;
        self.shared.wake.lock().unwrap_or_else(|e| e.into_inner()).0 = true;
        self.shared.signal.notify_all();
        Ok(v)
    }
}

fn delivery_loop(local: Store, pg: Arc<PgStore>, station_no: i64, shared: Arc<Shared>, every: Duration) {
    loop {
        {
            let mut w = shared.wake.lock().unwrap_or_else(|e| e.into_inner());
            if !w.0 && !w.1 {
                w = shared.signal.wait_timeout(w, every).unwrap_or_else(|e| e.into_inner()).0;
            }
            if w.1 {
                return;
            }
            w.0 = false;
        }
        match local.outbox_len() {
            Ok(0) => continue,
            Ok(_) => {}
            Err(e) => {
                tracing::error!("store queue unreadable: {e}");
                continue;
            }
        }
        match deliver(&local, &pg, station_no, &shared) {
            Ok(0) => {}
            Ok(n) => tracing::info!(entries = n, "local queue delivered to the shared store"),
            Err(e) => tracing::debug!("shared store still away: {e}"),
        }
    }
}

/// Take the outbox to the server, oldest first, until it is empty or the
/// server fails (the rest waits for the next try).
fn deliver(local: &Store, pg: &PgStore, station_no: i64, shared: &Shared) -> Result<usize, StoreError> {
    let _one = shared.delivering.lock().unwrap_or_else(|e| e.into_inner());
    let mut total = 0;
    let outcome = loop {
        let head = match local.outbox_head(BATCH) {
            Ok(h) => h,
            Err(e) => break Err(e),
        };
        if head.is_empty() {
            break Ok(total);
        }
        let mut ops = Vec::with_capacity(head.len());
        let mut unreadable = None;
        for (seq, json) in head {
            match serde_json::from_str::<Op>(&json) {
                Ok(op) => ops.push((seq, with_recorded_operator(op))),
                Err(e) => {
                    unreadable = Some((seq, e));
                    break;
                }
            }
        }
        // Kept, never dropped: what precedes it goes, the queue then waits there.
        let Some(&(last, _)) = ops.last() else {
            let (seq, e) = unreadable.expect("a non-empty head has a first entry");
            break Err(StoreError::Config(format!(
                "entry {seq} of the local queue in {} cannot be read ({e}); the queue waits there, nothing is \
                 dropped: upgrade the station if a newer one wrote it",
                local.path().display()
            )));
        };
        match pg.deliver(station_no, ops) {
            Ok(n) => total += n,
            Err(e) => break Err(e),
        }
        if let Err(e) = local.outbox_drop_through(last) {
            break Err(e);
        }
    };
    *shared.last_error.lock().unwrap_or_else(|e| e.into_inner()) = outcome.as_ref().err().map(|e| e.to_string());
    outcome
}

/// A run queued by a build before schema 3 carries no operator column: it
/// gets the one its result recorded, as the migrated rows did.
fn with_recorded_operator(op: Op) -> Op {
    match op {
        Op::Run(mut r) if r.operator.is_none() => {
            r.operator = r.result_json.as_deref().and_then(super::schema::recorded_operator);
            Op::Run(r)
        }
        op => op,
    }
}

/// The schema brought up to date and `local`'s station registered under
/// `name`: its number, remembered in `local` for the days the server is away.
pub(crate) fn register(local: &Store, pg: &PgStore, name: &str) -> Result<i64, StoreError> {
    let uid = match local.meta("station_uid")? {
        Some(u) => u,
        None => {
            let u = random_uid();
            local.set_meta("station_uid", &u)?;
            u
        }
    };
    pg.migrate()?;
    let no = pg.register_station(name, &uid)?;
    local.set_meta("station_no", &no.to_string())?;
    local.set_meta("station_name", name)?;
    Ok(no)
}

fn random_uid() -> String {
    use std::io::Read;
    let mut b = [0u8; 16];
    if std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b)).is_err() {
        // No urandom: time and pid still tell two stations apart.
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        b[..8].copy_from_slice(&(t.as_nanos() as u64).to_le_bytes());
        b[8..12].copy_from_slice(&std::process::id().to_le_bytes());
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

impl RunHistory for FleetStore {
    fn describe(&self) -> String {
        self.pg.describe()
    }
    fn list(&self) -> Result<Vec<RunSummary>, StoreError> {
        self.pg.list()
    }
    fn get(&self, id: i64) -> Result<RunRecord, StoreError> {
        self.pg.get(id)
    }
    fn stage1_records(&self, serial: &str) -> Result<Vec<Stage1Row>, StoreError> {
        self.pg.stage1_records(serial)
    }
    fn local_database(&self) -> Option<&Path> {
        Some(self.local.path())
    }
}

impl RunStore for FleetStore {
    fn station(&self) -> &str {
        RunStore::station(&self.local)
    }
    fn mark_interrupted(&self) -> Result<Vec<i64>, StoreError> {
        let ids = self.local.running_ids()?;
        for &id in &ids {
            self.finish(id, &RunStatus::Interrupted, None, None)?;
            tracing::warn!(
                run = id,
                "run was cut off (crash or power loss): marked interrupted; its capture can be replayed"
            );
        }
        Ok(ids)
    }
    fn begin(&self, run: &NewRun) -> Result<i64, StoreError> {
        self.write(|s| {
            let id = s.begin(run)?;
            Ok((id, Op::Run(Box::new(s.row(id)?))))
        })
    }
    fn set_capture(&self, id: i64, capture: &Path) -> Result<(), StoreError> {
        self.write(|s| {
            s.set_capture(id, capture)?;
            Ok(((), Op::Run(Box::new(s.row(id)?))))
        })
    }
    fn set_capture_digest(&self, id: i64, size: u64, sha256: &str) -> Result<(), StoreError> {
        self.write(|s| {
            s.set_capture_digest(id, size, sha256)?;
            Ok(((), Op::Run(Box::new(s.row(id)?))))
        })
    }
    fn finish(
        &self,
        id: i64,
        status: &RunStatus,
        result_json: Option<&str>,
        result_path: Option<&Path>,
    ) -> Result<(), StoreError> {
        self.write(|s| {
            s.finish(id, status, result_json, result_path)?;
            Ok(((), Op::Run(Box::new(s.row(id)?))))
        })
    }
    fn save_stage1(&self, rec: &Stage1Row) -> Result<(), StoreError> {
        self.write(|s| {
            s.save_stage1(rec)?;
            Ok(((), Op::Stage1(rec.clone())))
        })
    }
    fn flush(&self) -> Result<usize, StoreError> {
        self.deliver_now()
    }
    fn health(&self) -> StoreHealth {
        StoreHealth {
            kind: "postgres".into(),
            queued: self.local.outbox_len().unwrap_or(0),
            server_error: self.shared.last_error.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        }
    }
}
