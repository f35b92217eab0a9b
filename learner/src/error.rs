//! The crate's error type: every fallible operation in stride-learner returns [`Error`].

/// Errors from the learner's library code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An error from the shared domain code (shapes, config validation, bundles).
    #[error(transparent)]
    Common(#[from] stride_common::Error),
    /// A rollout or training batch whose parts disagree in length, or that is empty.
    #[error("inconsistent batch: {0}")]
    BadBatch(String),
    /// The environment does not fit the configuration (env count, widths).
    #[error("environment does not match the configuration: {0}")]
    EnvMismatch(String),
    /// The environment refused a step (wrong action width, or non-finite actions from a
    /// diverged policy).
    #[error("environment step failed: {0}")]
    Env(#[from] stride_common::env::EnvError),
    /// Saved training state that does not fit the configuration it is resumed with.
    #[error("the saved training state does not fit: {0}")]
    StateMismatch(String),
    /// A checkpoint file that is unreadable, truncated or corrupt.
    #[error("checkpoint {}: {reason}", path.display())]
    BadCheckpoint {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a run directory failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done, with the path.
        what: String,
        /// The operating system's error.
        source: std::io::Error,
    },
}

impl Error {
    /// An I/O error while doing `what`.
    pub fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Self::Io { what, source }
    }
}
