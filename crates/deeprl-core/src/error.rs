//! Errors of the core layer.

use thiserror::Error;

/// Everything that can go wrong in `deeprl-core` (and in environments built on it).
#[derive(Debug, Error)]
pub enum CoreError {
    /// An action that the environment's action space cannot hold.
    #[error("{env}: invalid action {action} for action space {space}: {reason}")]
    InvalidAction {
        /// Environment id.
        env: String,
        /// The action space, formatted.
        space: String,
        /// The offending action, formatted.
        action: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A physical state of the wrong length or with invalid values.
    #[error("{env}: invalid state: {reason}")]
    InvalidState {
        /// Environment id.
        env: String,
        /// What is wrong.
        reason: String,
    },
    /// `step` was called before `reset`, or after the episode ended without a reset.
    #[error("{env}: {reason}")]
    NeedsReset {
        /// Environment id.
        env: String,
        /// What happened.
        reason: String,
    },
    /// An operation the environment does not support (e.g. setting the state).
    #[error("{env}: {what} is not supported")]
    Unsupported {
        /// Environment id.
        env: String,
        /// What was asked for.
        what: String,
    },
    /// Shapes that do not fit together (buffers, batches, spaces).
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// An invalid argument or configuration value.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file's content could not be parsed.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A state snapshot that does not fit what reads it (see [`crate::snapshot`]).
    #[error("state snapshot: {0}")]
    Snapshot(String),
    /// A worker thread of a vectorized environment died.
    #[error("vector env worker {index} failed: {reason}")]
    Worker {
        /// Index of the sub-environment.
        index: usize,
        /// What happened.
        reason: String,
    },
}

/// `Result` with [`CoreError`].
pub type Result<T, E = CoreError> = std::result::Result<T, E>;
