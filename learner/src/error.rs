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
}
