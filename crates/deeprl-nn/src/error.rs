//! Errors of the neural-network layer.

use thiserror::Error;

/// Everything that can go wrong in `deeprl-nn`.
#[derive(Debug, Error)]
pub enum NnError {
    /// A candle operation failed; `context` says which of ours.
    #[error("{context}: {source}")]
    Candle {
        /// What we were doing (e.g. `"Mlp pi: layer 1 forward"`).
        context: String,
        /// The underlying candle error.
        #[source]
        source: candle_core::Error,
    },
    /// Shapes that do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// An invalid argument or configuration value.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// Two parameter sets that should match do not (names, shapes or dtypes).
    #[error("parameter mismatch: {0}")]
    ParamMismatch(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint file is missing, corrupt, truncated, or does not fit the parameters.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// An error of the core layer (e.g. a state snapshot that does not fit).
    #[error(transparent)]
    Core(#[from] deeprl_core::CoreError),
}

impl From<candle_core::Error> for NnError {
    fn from(source: candle_core::Error) -> Self {
        NnError::Candle { context: "candle".to_string(), source }
    }
}

/// `Result` with [`NnError`].
pub type Result<T, E = NnError> = std::result::Result<T, E>;

/// Attaches our context to a candle result.
pub trait CandleContext<T> {
    /// Wraps a candle error as [`NnError::Candle`] with the given context.
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T> CandleContext<T> for std::result::Result<T, candle_core::Error> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|source| NnError::Candle { context: context(), source })
    }
}
