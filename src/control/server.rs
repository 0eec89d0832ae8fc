//! The control socket server.

use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::unix::OwnedReadHalf;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::broadcast::error::RecvError;
use tokio_util::sync::CancellationToken;

use super::hub::ControlCommand;
use super::hub::Hub;
use super::protocol::{parse_request, Message, Request, Version, MAX_LINE};

#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("control socket {path}: another station is already listening there; stop it or set control.socket")]
    InUse { path: PathBuf },
    #[error("control socket {path}: {source}; check control.socket and the directory's permissions")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Bind the socket (mode 0660), replacing a stale one.
pub fn bind(path: &Path) -> Result<UnixListener, ControlError> {
    let io = |source| ControlError::Io { path: path.to_path_buf(), source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_socket() {
            return Err(io(std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "a file that is not a socket is in the way",
            )));
        }
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(ControlError::InUse { path: path.to_path_buf() });
        }
        std::fs::remove_file(path).map_err(io)?;
    }
    let listener = UnixListener::bind(path).map_err(io)?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660)).map_err(io)?;
    Ok(listener)
}

/// Serve until `cancel`; removes the socket file at the end.
pub async fn serve(listener: UnixListener, path: PathBuf, hub: Arc<Hub>, cancel: CancellationToken) {
    let tracker = tokio_util::task::TaskTracker::new();
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            conn = listener.accept() => match conn {
                Ok((stream, _)) => {
                    tracker.spawn(connection(stream, hub.clone(), cancel.clone()));
                }
                Err(e) => {
                    tracing::warn!("control socket accept: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                }
            },
        }
    }
    tracker.close();
    let _ = std::fs::remove_file(&path);
}

/// Newline-delimited lines of at most [`MAX_LINE`] bytes; the state lives
/// outside the read future so that a `select!` may drop it mid-line.
struct LineReader {
    r: BufReader<OwnedReadHalf>,
    buf: Vec<u8>,
    discarding: bool,
}

enum Line {
    Text(String),
    TooLong,
    Eof,
}

impl LineReader {
    async fn next(&mut self) -> std::io::Result<Line> {
        loop {
            let avail = self.r.fill_buf().await?;
            if avail.is_empty() {
                return Ok(Line::Eof);
            }
            let (take, end) = match avail.iter().position(|&b| b == b'\n') {
                Some(i) => (i, true),
                None => (avail.len(), false),
            };
            if !self.discarding {
                if self.buf.len() + take > MAX_LINE {
                    self.discarding = true;
                    self.buf.clear();
                } else {
                    self.buf.extend_from_slice(&avail[..take]);
                }
            }
            self.r.consume(if end { take + 1 } else { take });
            if end {
                let was_discarding = std::mem::take(&mut self.discarding);
                let line = std::mem::take(&mut self.buf);
                return Ok(if was_discarding {
                    Line::TooLong
                } else {
                    Line::Text(String::from_utf8_lossy(&line).into_owned())
                });
            }
        }
    }
}

async fn connection(stream: UnixStream, hub: Arc<Hub>, cancel: CancellationToken) {
    let (r, mut w) = stream.into_split();
    let mut lines = LineReader { r: BufReader::new(r), buf: Vec::new(), discarding: false };
    let mut watch: Option<tokio::sync::broadcast::Receiver<Message>> = None;
    // The greeting, as gpsd does: a client knows whom it talks to.
    if w.write_all(Message::Version(Version::current()).to_line().as_bytes()).await.is_err() {
        return;
    }
    loop {
        let event = async {
            match watch.as_mut() {
                Some(rx) => rx.recv().await,
                None => std::future::pending().await,
            }
        };
        let out = tokio::select! {
            _ = cancel.cancelled() => break,
            line = lines.next() => match line {
                Ok(Line::Eof) => break,
                Ok(Line::TooLong) => Message::error(format!("request longer than {MAX_LINE} bytes: discarded")),
                Err(e) => {
                    tracing::debug!("control connection: {e}");
                    break;
                }
                Ok(Line::Text(line)) => {
                    if line.trim().is_empty() {
                        continue;
                    }
                    match parse_request(&line) {
                        Err(e) => Message::error(e.to_string()),
                        Ok(Request::Watch) => {
                            watch = Some(hub.subscribe());
                            Message::Status(Box::new(hub.status()))
                        }
                        Ok(req) => handle(&hub, req).await,
                    }
                }
            },
            ev = event => match ev {
                Ok(msg) => msg,
                Err(RecvError::Lagged(n)) => Message::warning(format!("watch fell behind: {n} events dropped")),
                Err(RecvError::Closed) => break,
            },
        };
        if w.write_all(hub.line(&out).as_bytes()).await.is_err() {
            break;
        }
    }
}

/// One request, answered: the same action for the socket and the web page.
pub async fn handle(hub: &Hub, req: Request) -> Message {
    let reply = match req {
        Request::Result { run } => {
            return match (hub.last_result(), run) {
                (None, _) => Message::error("no run has ended since the station started: see `station results list`"),
                (Some(r), Some(n)) if r.run != n => Message::error(format!(
                    "run {n} is not the last run ({}): its result is in the store, `station results show {n}`",
                    r.run
                )),
                (Some(r), _) => Message::Result(r),
            };
        }
        Request::Status | Request::Watch => Ok(hub.status()),
        Request::Confirm => hub.confirm(),
        Request::Start(start) => hub.command(|tx| ControlCommand::Start(start, tx)).await,
        Request::Abort { reason } => hub.command(|tx| ControlCommand::Abort(reason, tx)).await,
    };
    match reply {
        Ok(status) => Message::Status(Box::new(status)),
        Err(e) => Message::error(e.to_string()),
    }
}
