//! The meeting point of a run and its watchers: the current status, a
//! broadcast of events, operator confirms, and start/abort commands.

use std::sync::{Arc, Mutex};

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use super::protocol::{Message, Prompt, RunResult, StartRequest, State, Status};

/// A command for whoever runs the jobs (the daemon's supervisor, or the
/// foreground `station run`).
#[derive(Debug)]
pub enum ControlCommand {
    Start(StartRequest, oneshot::Sender<Result<Status, String>>),
    Abort(Option<String>, oneshot::Sender<Result<Status, String>>),
}

/// A confirm or a start/abort the hub could not pass on; its text is what
/// the client is told.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HubError {
    #[error("nothing to confirm: no prompt is waiting for the operator")]
    NothingToConfirm,
    #[error("nothing to confirm: no prompt is waiting for the operator (prompt {0} was already confirmed)")]
    AlreadyConfirmed(u64),
    /// The job runner is gone (its channel closed: nothing more to say).
    #[error("the station is shutting down")]
    ShuttingDown,
    /// The job runner's own answer, as it gave it.
    #[error("{0}")]
    Refused(String),
}

pub struct Hub {
    events: broadcast::Sender<Message>,
    status: watch::Sender<Status>,
    confirm_tx: mpsc::UnboundedSender<u64>,
    confirm_rx: tokio::sync::Mutex<mpsc::UnboundedReceiver<u64>>,
    commands: mpsc::Sender<ControlCommand>,
    next_prompt: Mutex<u64>,
    /// The prompt last confirmed: a late second confirm is told so.
    last_confirmed: Mutex<Option<u64>>,
    /// The last run's outcome with its full result (the status keeps only
    /// the outcome: a status reply stays small).
    last_result: Mutex<Option<RunResult>>,
    /// `last_result` encoded once as a protocol line, for every watcher and
    /// `result` request (each encoding its own copy held ~0.5 MB a watcher).
    last_result_line: Mutex<Option<Arc<str>>>,
}

impl Hub {
    /// The hub, and the receiving end of start/abort commands.
    pub fn new() -> (Arc<Self>, mpsc::Receiver<ControlCommand>) {
        let (events, _) = broadcast::channel(1024);
        let (status, _) = watch::channel(Status::default());
        let (confirm_tx, confirm_rx) = mpsc::unbounded_channel();
        let (commands, commands_rx) = mpsc::channel(16);
        let hub = Self {
            events,
            status,
            confirm_tx,
            confirm_rx: tokio::sync::Mutex::new(confirm_rx),
            commands,
            next_prompt: Mutex::new(1),
            last_confirmed: Mutex::new(None),
            last_result: Mutex::new(None),
            last_result_line: Mutex::new(None),
        };
        (Arc::new(hub), commands_rx)
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Message> {
        self.events.subscribe()
    }

    pub fn status(&self) -> Status {
        self.status.borrow().clone()
    }

    pub fn watch_status(&self) -> watch::Receiver<Status> {
        self.status.subscribe()
    }

    pub fn update_status(&self, f: impl FnOnce(&mut Status)) {
        self.status.send_modify(f);
    }

    /// Send an event to every watcher and fold it into the status.
    pub fn publish(&self, msg: Message) {
        if let Message::Result(_) = &msg {
            // Encoded before it is the last result, so `line` never pairs
            // this result with the previous one's line.
            *self.last_result_line.lock().unwrap_or_else(|e| e.into_inner()) = Some(msg.to_line().into());
        }
        self.status.send_modify(|s| match &msg {
            Message::Progress(p) => s.progress = Some(p.clone()),
            Message::Prompt(p) => {
                s.prompt = Some(p.clone());
                if p.confirm {
                    s.state = State::WaitingConfirm;
                }
            }
            Message::Result(r) => {
                s.last = Some(RunResult { result: None, ..r.clone() });
                *self.last_result.lock().unwrap_or_else(|e| e.into_inner()) = Some(r.clone());
            }
            _ => {}
        });
        let _ = self.events.send(msg);
    }

    /// `msg` as one protocol line. The last run's result is encoded once,
    /// when published, and shared by every connection that sends it.
    pub fn line(&self, msg: &Message) -> Arc<str> {
        if let Message::Result(r) = msg {
            let last = self.last_result.lock().unwrap_or_else(|e| e.into_inner());
            let same = match (last.as_ref().and_then(|l| l.result.as_ref()), r.result.as_ref()) {
                (Some(a), Some(b)) => Arc::ptr_eq(a, b) && last.as_ref().is_some_and(|l| l.run == r.run),
                _ => false,
            };
            if same {
                if let Some(line) = self.last_result_line.lock().unwrap_or_else(|e| e.into_inner()).clone() {
                    return line;
                }
            }
        }
        msg.to_line().into()
    }

    /// The last run's outcome with its full result, if a run has ended.
    pub fn last_result(&self) -> Option<RunResult> {
        self.last_result.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    pub fn next_prompt_id(&self) -> u64 {
        let mut n = self.next_prompt.lock().unwrap_or_else(|e| e.into_inner());
        let id = *n;
        *n += 1;
        id
    }

    /// The operator says the prompted step is done. Taken at once (the
    /// prompt leaves the status), so that of two confirms of one prompt (the
    /// page and `station ctl confirm`) the first wins and the second is told.
    pub fn confirm(&self) -> Result<Status, HubError> {
        // Held across the take: a confirm that loses the race sees the winner's id.
        let mut last = self.last_confirmed.lock().unwrap_or_else(|e| e.into_inner());
        let mut taken = None;
        self.status.send_if_modified(|s| match (&s.state, &s.prompt) {
            (State::WaitingConfirm, Some(p)) if p.confirm => {
                taken = Some(p.id);
                s.prompt = None;
                s.state = State::Running;
                true
            }
            _ => false,
        });
        match taken {
            Some(id) => {
                *last = Some(id);
                let _ = self.confirm_tx.send(id);
                Ok(self.status())
            }
            None => Err(match *last {
                Some(id) if self.status().prompt.is_none() => HubError::AlreadyConfirmed(id),
                _ => HubError::NothingToConfirm,
            }),
        }
    }

    /// Publish `prompt` and wait for its confirm; `None` when cancelled.
    pub async fn prompt_and_wait(&self, prompt: Prompt, cancel: &CancellationToken) -> Option<()> {
        let mut rx = self.confirm_rx.lock().await;
        while rx.try_recv().is_ok() {} // stale confirms do not count
        let id = prompt.id;
        self.publish(Message::Prompt(prompt));
        loop {
            tokio::select! {
                _ = cancel.cancelled() => return None,
                got = rx.recv() => match got {
                    Some(got) if got == id => break,
                    Some(_) => continue,
                    None => return None,
                },
            }
        }
        self.status.send_modify(|s| {
            s.prompt = None;
            if s.state == State::WaitingConfirm {
                s.state = State::Running;
            }
        });
        Some(())
    }

    /// Pass a start/abort to the job runner and wait for its answer.
    pub async fn command(
        &self,
        make: impl FnOnce(oneshot::Sender<Result<Status, String>>) -> ControlCommand,
    ) -> Result<Status, HubError> {
        let (tx, rx) = oneshot::channel();
        self.commands.send(make(tx)).await.map_err(|_| HubError::ShuttingDown)?;
        rx.await.map_err(|_| HubError::ShuttingDown)?.map_err(HubError::Refused)
    }
}
