//! The control socket server.

use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use futures::{SinkExt, StreamExt};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::broadcast::error::RecvError;
use tokio_util::codec::{Framed, LinesCodec, LinesCodecError};
use tokio_util::sync::CancellationToken;

use super::hub::ControlCommand;
use super::{parse_request, Hub, Message, Request, MAX_LINE};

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

async fn connection(stream: UnixStream, hub: Arc<Hub>, cancel: CancellationToken) {
    let mut framed = Framed::new(stream, LinesCodec::new_with_max_length(MAX_LINE));
    let mut watch: Option<tokio::sync::broadcast::Receiver<Message>> = None;
    loop {
        let event = async {
            match watch.as_mut() {
                Some(rx) => rx.recv().await,
                None => std::future::pending().await,
            }
        };
        let out = tokio::select! {
            _ = cancel.cancelled() => break,
            line = framed.next() => match line {
                None => break,
                Some(Err(LinesCodecError::MaxLineLengthExceeded)) => {
                    Message::error(format!("request longer than {MAX_LINE} bytes: discarded"))
                }
                Some(Err(LinesCodecError::Io(e))) => {
                    tracing::debug!("control connection: {e}");
                    break;
                }
                Some(Ok(line)) => {
                    if line.trim().is_empty() {
                        continue;
                    }
                    match parse_request(&line) {
                        Err(e) => Message::error(e),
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
                Err(RecvError::Lagged(n)) => Message::error(format!("watch fell behind: {n} events dropped")),
                Err(RecvError::Closed) => break,
            },
        };
        if framed.send(out.to_line().trim_end_matches('\n')).await.is_err() {
            break;
        }
    }
}

async fn handle(hub: &Hub, req: Request) -> Message {
    let reply = match req {
        Request::Status | Request::Watch => Ok(hub.status()),
        Request::Confirm => hub.confirm(),
        Request::Start(start) => hub.command(|tx| ControlCommand::Start(start, tx)).await,
        Request::Abort { reason } => hub.command(|tx| ControlCommand::Abort(reason, tx)).await,
    };
    match reply {
        Ok(status) => Message::Status(Box::new(status)),
        Err(e) => Message::error(e),
    }
}
