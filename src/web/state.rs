//! What the page's handlers share.

use std::sync::{Arc, Mutex};

use tokio_util::sync::CancellationToken;

use super::{auth, live};
use crate::control::Hub;
use crate::report::SpecConfig;
use crate::store::RunStore;

/// What the handlers share.
pub struct WebState {
    pub hub: Arc<Hub>,
    pub store: Arc<Mutex<Box<dyn RunStore>>>,
    /// For a stored run whose config snapshot cannot be read.
    pub spec: SpecConfig,
    pub access: auth::Access,
    pub live: Arc<live::Live>,
    pub cancel: CancellationToken,
}
