//! Binding `[web] listen` and serving the page: the server's start and its
//! errors.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use tokio_util::sync::CancellationToken;

use super::state::WebState;
use super::{auth, live, routes};
use crate::control::Hub;
use crate::store::RunStore;

#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error("web.listen {addr}: {source}; is another program (or station) on that port? change web.listen")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error(transparent)]
    Token(#[from] auth::TokenError),
}

/// A running page server.
pub struct WebServer {
    pub addr: SocketAddr,
    pub task: tokio::task::JoinHandle<()>,
}

/// Bind `[web] listen` and serve until `cancel`; `None` when the page is off.
pub async fn start(
    cfg: &crate::config::Config,
    hub: Arc<Hub>,
    store: Arc<Mutex<Box<dyn RunStore>>>,
    cancel: CancellationToken,
) -> Result<Option<WebServer>, WebError> {
    let Some(addr) = cfg.web.listen_addr() else {
        return Ok(None);
    };
    let access = auth::Access::from_config(&cfg.web, addr).map_err(WebError::Token)?;
    let listener = tokio::net::TcpListener::bind(addr).await.map_err(|source| WebError::Bind { addr, source })?;
    let addr = listener.local_addr().map_err(|source| WebError::Bind { addr, source })?;
    let live = live::Live::follow(&hub, cancel.clone());
    let state = Arc::new(WebState { hub, store, spec: cfg.spec.clone(), access, live, cancel: cancel.clone() });
    let app = routes::router(state);
    let task = tokio::spawn(async move {
        let served = axum::serve(listener, app).with_graceful_shutdown(cancel.cancelled_owned()).await;
        if let Err(e) = served {
            tracing::error!("web page server: {e}");
        }
    });
    tracing::info!(address = %addr, "web page on http://{addr}/");
    Ok(Some(WebServer { addr, task }))
}
