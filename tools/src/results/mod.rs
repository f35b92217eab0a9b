//! Results a reader can check, kept with the run.
//!
//! - [`summary`]: `train-summary.json`, the env steps, wall seconds, steps/s and actors of
//!   each session of `stride train` and `stride train-serial` in a run directory.

pub mod summary;

use std::path::PathBuf;

/// Errors of reading and writing results.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file that does not hold what it should (a JSON file of another shape, a config that
    /// does not parse).
    #[error("{path}: {what}")]
    Bad {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
    /// Writing a file atomically failed.
    #[error(transparent)]
    Write(#[from] stride_learner::Error),
}

/// Reads a whole file, naming it in the error.
fn read_text(path: &std::path::Path) -> Result<String, ResultsError> {
    std::fs::read_to_string(path).map_err(|source| ResultsError::Io {
        path: path.to_path_buf(),
        source,
    })
}
