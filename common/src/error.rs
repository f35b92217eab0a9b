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
