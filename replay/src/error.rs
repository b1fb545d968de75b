//! [`ReplayError`], the replay server's error (named `replay::ReplayError`), in a module of its
//! own so that the receive thread's module and the crate root do not need each other for it.

use proto::runfile::RunFileError;

/// Errors of the replay server.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ReplayError {
    /// A bad config.
    #[error(transparent)]
    Config(#[from] RunFileError),
    /// iceoryx2 refused a node, service or port.
    #[error("iceoryx2: {0}")]
    Iceoryx(String),
    /// Binding or serving gRPC failed.
    #[error("grpc: {0}")]
    Grpc(String),
    /// Files or threads.
    #[error("io: {0}")]
    Io(String),
    /// A snapshot that cannot be restored (the message names the file and the fault).
    #[error("{0}")]
    Snapshot(String),
}
