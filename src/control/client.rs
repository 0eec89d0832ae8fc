//! A blocking client of the control socket (for `station ctl` and tests).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;

use super::protocol::{Message, Request, Version, PROTO_MAJOR};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("cannot connect to the station at {path}: {source}; is `station daemon` (or `station run`) running, and is control.socket the same path?")]
    Connect { path: String, source: std::io::Error },
    #[error("control socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("the station closed the connection")]
    Closed,
    #[error("the station sent something that is not a protocol message ({0})")]
    Garbage(String),
    #[error("the station (release {release}) speaks control protocol {major}, this client {ours}: use the `station` binary of the same release")]
    Protocol { release: String, major: u32, ours: u32 },
}

pub struct Client {
    reader: BufReader<UnixStream>,
    writer: UnixStream,
    version: Version,
}

/// How long a station may take to greet a new connection.
const GREETING_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

impl Client {
    pub fn connect(path: &Path) -> Result<Self, ClientError> {
        let stream = UnixStream::connect(path)
            .map_err(|source| ClientError::Connect { path: path.display().to_string(), source })?;
        let writer = stream.try_clone()?;
        stream.set_read_timeout(Some(GREETING_TIMEOUT))?;
        let mut reader = BufReader::new(stream);
        let version = match read_message(&mut reader)? {
            Message::Version(v) => v,
            m => return Err(ClientError::Garbage(format!("expected a version greeting, got {}", m.to_line().trim()))),
        };
        if version.proto_major != PROTO_MAJOR {
            return Err(ClientError::Protocol {
                release: version.release,
                major: version.proto_major,
                ours: PROTO_MAJOR,
            });
        }
        reader.get_ref().set_read_timeout(None)?;
        Ok(Self { reader, writer, version })
    }

    /// What the station said it is when we connected.
    pub fn version(&self) -> &Version {
        &self.version
    }

    pub fn send(&mut self, req: &Request) -> Result<(), ClientError> {
        let mut line = serde_json::to_string(req).map_err(|e| ClientError::Garbage(e.to_string()))?;
        line.push('\n');
        self.send_raw(&line)
    }

    /// Send raw bytes (tests send garbage this way).
    pub fn send_raw(&mut self, line: &str) -> Result<(), ClientError> {
        self.writer.write_all(line.as_bytes())?;
        Ok(())
    }

    /// The next message.
    pub fn recv(&mut self) -> Result<Message, ClientError> {
        read_message(&mut self.reader)
    }

    /// Send a request and read its reply.
    pub fn call(&mut self, req: &Request) -> Result<Message, ClientError> {
        self.send(req)?;
        self.recv()
    }

    pub fn set_read_timeout(&self, t: Option<std::time::Duration>) -> Result<(), ClientError> {
        self.reader.get_ref().set_read_timeout(t)?;
        Ok(())
    }
}

fn read_message(reader: &mut BufReader<UnixStream>) -> Result<Message, ClientError> {
    let mut line = String::new();
    if reader.read_line(&mut line)? == 0 {
        return Err(ClientError::Closed);
    }
    serde_json::from_str(&line).map_err(|e| ClientError::Garbage(format!("{e}: {}", line.trim())))
}
