//! The learner's stop request, shared by the signal handler, the update thread and the tasks.

use std::sync::Arc;

use tokio::sync::watch;

/// A request to stop (SIGTERM, SIGINT, or a test): the update thread finishes its current
/// update, writes the checkpoint and the summary (stop reason `signal`) and the learner exits.
#[derive(Debug, Clone)]
pub struct StopHandle {
    sender: Arc<watch::Sender<bool>>,
}

impl Default for StopHandle {
    fn default() -> Self {
        Self::new()
    }
}

impl StopHandle {
    /// A handle with no stop requested.
    pub fn new() -> Self {
        Self { sender: Arc::new(watch::channel(false).0) }
    }

    /// Requests the stop (idempotent).
    pub fn request(&self) {
        self.sender.send_replace(true);
    }

    /// Whether a stop was requested.
    pub fn is_requested(&self) -> bool {
        *self.sender.borrow()
    }

    /// A receiver that turns true on the request.
    pub fn subscribe(&self) -> watch::Receiver<bool> {
        self.sender.subscribe()
    }
}
