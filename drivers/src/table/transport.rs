//! One command line out, one reply line back.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncWrite, AsyncWriteExt, BufReader};

use super::error::TableError;

pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// The table link: send `line` (no line ending), return the reply line
/// (trimmed). A link that fails once is treated as lost by the client.
pub trait LineTransport: Send {
    fn exchange<'a>(&'a mut self, line: &'a str) -> BoxFuture<'a, Result<String, TableError>>;
    /// For messages: "tcp 127.0.0.1:9878", "serial /dev/ttyS0".
    fn describe(&self) -> String;
}

/// Any byte stream: a TCP connection or a serial port.
pub struct StreamLink<S> {
    stream: BufReader<S>,
    name: String,
    reply_timeout: Duration,
    buf: String,
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send> StreamLink<S> {
    pub fn new(stream: S, name: impl Into<String>, reply_timeout: Duration) -> Self {
        Self { stream: BufReader::new(stream), name: name.into(), reply_timeout, buf: String::new() }
    }
}

impl StreamLink<tokio::net::TcpStream> {
    /// Connect over TCP (docs/icd.md section 6: default port 9878).
    pub async fn tcp(address: &str, reply_timeout: Duration) -> Result<Self, TableError> {
        let connect = tokio::net::TcpStream::connect(address);
        let stream = match tokio::time::timeout(reply_timeout.max(Duration::from_secs(1)), connect).await {
            Ok(Ok(s)) => s,
            Ok(Err(source)) => return Err(TableError::Connect { target: address.to_string(), source }),
            Err(_) => {
                return Err(TableError::Connect {
                    target: address.to_string(),
                    source: std::io::Error::new(std::io::ErrorKind::TimedOut, "connect timed out"),
                })
            }
        };
        let _ = stream.set_nodelay(true);
        Ok(Self::new(stream, format!("tcp {address}"), reply_timeout))
    }
}

impl StreamLink<tokio_serial::SerialStream> {
    /// Open a serial line at `baud` 8N1 (ICD: 9600).
    pub fn serial(device: &str, baud: u32, reply_timeout: Duration) -> Result<Self, TableError> {
        let builder = tokio_serial::new(device, baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One);
        let port = tokio_serial::SerialStream::open(&builder).map_err(|e| TableError::Connect {
            target: device.to_string(),
            source: std::io::Error::other(
                if matches!(e.kind, tokio_serial::ErrorKind::Io(std::io::ErrorKind::PermissionDenied)) {
                    format!("{e}; add the user to group dialout")
                } else {
                    e.to_string()
                },
            ),
        })?;
        Ok(Self::new(port, format!("serial {device}"), reply_timeout))
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send> LineTransport for StreamLink<S> {
    fn exchange<'a>(&'a mut self, line: &'a str) -> BoxFuture<'a, Result<String, TableError>> {
        Box::pin(async move {
            let lost = |e: std::io::Error| TableError::Lost { reason: format!("{}: {e}", self.name) };
            let mut out = Vec::with_capacity(line.len() + 2);
            out.extend_from_slice(line.as_bytes());
            out.extend_from_slice(b"\r\n");
            self.stream
                .write_all(&out)
                .await
                .map_err(|e| TableError::Lost { reason: format!("{}: {e}", self.name) })?;
            self.stream.flush().await.map_err(|e| TableError::Lost { reason: format!("{}: {e}", self.name) })?;
            self.buf.clear();
            let timeout = self.reply_timeout;
            let read = tokio::time::timeout(timeout, self.stream.read_line(&mut self.buf)).await;
            match read {
                Err(_) => Err(TableError::NoReply { command: line.to_string(), timeout }),
                Ok(Err(e)) => Err(lost(e)),
                Ok(Ok(0)) => {
                    Err(TableError::Lost { reason: format!("{}: the controller closed the connection", self.name) })
                }
                Ok(Ok(_)) => Ok(self.buf.trim().to_string()),
            }
        })
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

type MockHandler = dyn FnMut(&str) -> Option<String> + Send;

/// In-memory link for tests: `handler(line)` gives the reply, `None` drops
/// the link. Every line sent is recorded in [`MockLink::log`].
pub struct MockLink {
    handler: Box<MockHandler>,
    log: Arc<Mutex<Vec<String>>>,
    dead: bool,
}

impl MockLink {
    pub fn new(handler: impl FnMut(&str) -> Option<String> + Send + 'static) -> Self {
        Self { handler: Box::new(handler), log: Arc::default(), dead: false }
    }

    /// The commands sent so far (shared: keep a clone before handing the link over).
    pub fn log(&self) -> Arc<Mutex<Vec<String>>> {
        self.log.clone()
    }
}

impl LineTransport for MockLink {
    fn exchange<'a>(&'a mut self, line: &'a str) -> BoxFuture<'a, Result<String, TableError>> {
        Box::pin(async move {
            if let Ok(mut log) = self.log.lock() {
                log.push(line.to_string());
            }
            if self.dead {
                return Err(TableError::Lost { reason: "mock link dropped".into() });
            }
            // Let other tasks run, as a real link would.
            tokio::task::yield_now().await;
            match (self.handler)(line) {
                Some(reply) => Ok(reply),
                None => {
                    self.dead = true;
                    Err(TableError::Lost { reason: "mock link dropped".into() })
                }
            }
        })
    }

    fn describe(&self) -> String {
        "mock".into()
    }
}
