//! The crate's error type: every fallible operation in stride-common returns [`Error`].

/// Errors from stride-common's domain code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range; `field` is its dotted path in the TOML file.
    #[error("invalid config value for `{field}`: {reason}")]
    InvalidConfig {
        /// Dotted path of the offending field, e.g. `ppo.learning_rate`.
        field: String,
        /// What is wrong with it and what would be accepted.
        reason: String,
    },
    /// A configuration file is not valid TOML or does not fit the schema (unknown keys, wrong
    /// types); the message from the parser names the key and the line.
    #[error("cannot parse config: {0}")]
    ConfigParse(#[from] toml::de::Error),
    /// A network description cannot be built (zero-sized layer, no hidden layer, ...).
    #[error("invalid policy spec: {0}")]
    InvalidSpec(String),
    /// A buffer handed to the policy code has the wrong length for the shapes it was told.
    #[error("wrong length for {what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// Which buffer.
        what: &'static str,
        /// The length the shapes imply.
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// A policy bundle's bytes are truncated, have the wrong magic or format version, or
    /// disagree with themselves.
    #[error("malformed policy bundle: {0}")]
    BadBundle(String),
    /// Recorded reference data (Gymnasium traces) is missing or malformed.
    #[error("bad reference data: {0}")]
    BadReference(String),
    /// A policy does not fit the env it is to act on (observation or action width, or the
    /// width of its observation statistics).
    #[error("the policy does not fit the environment: {0}")]
    IncompatiblePolicy(String),
    /// A sampler's settings are unusable (slots out of range, a first seed outside the
    /// assigned range).
    #[error("invalid sampler settings: {0}")]
    BadSettings(String),
    /// Every episode seed of a sampler's range has been used.
    #[error("the assigned seed range [{start}, {end}) is used up")]
    SeedsExhausted {
        /// First seed of the range.
        start: u64,
        /// One past the last seed.
        end: u128,
    },
    /// The environment refused a step (e.g. a non-finite action from a diverged policy).
    #[error("environment: {0}")]
    Env(#[from] crate::env::EnvError),
    /// A fragment being built is malformed.
    #[error("fragment: {0}")]
    Fragment(#[from] crate::rollout::FragmentError),
}

/// Checks that a buffer has the length its shapes imply.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), Error> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}
