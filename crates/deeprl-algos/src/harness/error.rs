//! The harness error type.

use std::path::{Path, PathBuf};

use deeprl_core::CoreError;
use thiserror::Error;

/// Everything that can go wrong while configuring, running, logging or plotting a training run.
#[derive(Debug, Error)]
pub enum HarnessError {
    /// A configuration key that the algorithm's config does not have.
    #[error("unknown config key `{key}`{}; valid keys: {}", suggestion_text(.suggestion), .valid.join(", "))]
    UnknownKey {
        /// The key as given (dotted path for nested keys).
        key: String,
        /// Every key the config accepts (dotted paths).
        valid: Vec<String>,
        /// The valid key closest to the one given, if any is close.
        suggestion: Option<String>,
    },
    /// A configuration value of the wrong type.
    #[error("config key `{key}`: expected {expected}, got {found}")]
    ConfigType {
        /// The key (dotted path).
        key: String,
        /// The type the key takes, e.g. `a float`.
        expected: String,
        /// What was given, e.g. `a string ("fast")`.
        found: String,
    },
    /// A malformed configuration source (bad `--set`, unparsable TOML, a rejected value).
    #[error("config: {0}")]
    Config(String),
    /// The config parsed but its `validate()` rejected it.
    #[error("invalid config: {0}")]
    InvalidConfig(String),
    /// A loss, gradient or parameter became NaN or infinite: the run stopped before writing
    /// another checkpoint, so the last one written is the last good state.
    #[error(
        "training diverged at step {step}: {what} is not finite; the last checkpoint before it is kept. \
         Lower the learning rate (`--set learning_rate=...`) or clip gradients harder (`max_grad_norm`)"
    )]
    Diverged {
        /// Environment step at which it was seen.
        step: u64,
        /// What became non-finite and its value (`critic loss = NaN`).
        what: String,
    },
    /// A file or folder could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file's content could not be parsed.
    #[error("{}: {reason}", .path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Drawing a plot failed.
    #[error("plot {}: {reason}", .path.display())]
    Plot {
        /// The image being drawn.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// An invalid argument to a harness function (e.g. a metric key with a comma).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A malformed message between actors and learners (truncated, corrupted, foreign, of
    /// another format version or of the wrong shape): what is wrong with it.
    #[error("malformed message: {0}")]
    Message(String),
    /// The transport between actors and learners failed (a broker unreachable, refused, or
    /// closed), with where and what was being done; never carries a password.
    #[error("transport: {0}")]
    Transport(String),
    /// An environment error (invalid action, reset needed, ...).
    #[error(transparent)]
    Env(#[from] CoreError),
    /// An error of the network layer passed on with `?` (wrap it with
    /// [`HarnessError::algorithm`] where saying what was being done helps).
    #[error(transparent)]
    Nn(#[from] deeprl_nn::NnError),
    /// An error from an algorithm's own machinery (networks, tensors, optimisers), with what
    /// was being done.
    #[error("{context}: {source}")]
    Algorithm {
        /// What was being done, e.g. `policy forward pass`.
        context: String,
        /// The underlying error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn suggestion_text(s: &Option<String>) -> String {
    match s {
        Some(s) => format!(" (did you mean `{s}`?)"),
        None => String::new(),
    }
}

impl HarnessError {
    /// An [`HarnessError::Io`] for `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        HarnessError::Io { path: path.as_ref().to_path_buf(), source }
    }

    /// An [`HarnessError::Parse`] for `path`.
    pub fn parse(path: impl AsRef<Path>, reason: impl Into<String>) -> Self {
        HarnessError::Parse { path: path.as_ref().to_path_buf(), reason: reason.into() }
    }

    /// Wraps an algorithm-side error (e.g. from the network layer) with what was being done:
    /// `result.map_err(|e| HarnessError::algorithm("policy update", e))?`.
    pub fn algorithm(context: impl Into<String>, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        HarnessError::Algorithm { context: context.into(), source: Box::new(source) }
    }
}

/// `r` with its error wrapped as [`HarnessError::Algorithm`], naming what was being done.
pub fn with_context<T, E: std::error::Error + Send + Sync + 'static>(
    what: &str,
    r: std::result::Result<T, E>,
) -> Result<T> {
    r.map_err(|e| HarnessError::algorithm(what, e))
}

/// The divergence guard of every gradient learner: `Err(Diverged)` unless `value` is finite.
pub fn check_finite(what: &str, value: f64, step: u64) -> Result<()> {
    if value.is_finite() { Ok(()) } else { Err(HarnessError::Diverged { step, what: format!("{what} = {value}") }) }
}

/// `Result` with [`HarnessError`].
pub type Result<T, E = HarnessError> = std::result::Result<T, E>;

#[cfg(test)]
mod nn_error_tests {
    use super::*;

    #[test]
    fn network_layer_errors_pass_through_the_question_mark() {
        fn fails() -> Result<()> {
            Err(deeprl_nn::NnError::Shape("3 inputs for 4".into()))?
        }
        let err = fails().unwrap_err();
        assert!(matches!(err, HarnessError::Nn(_)));
        assert_eq!(err.to_string(), "shape mismatch: 3 inputs for 4");
    }
}
