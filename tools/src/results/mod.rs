//! Results a reader can check: compact copies of run directories kept in the repository, the
//! tables generated from them, and the README blocks those tables and the plots fill.
//!
//! - [`summary`]: `train-summary.json`, the env steps, wall seconds, steps/s and actors of
//!   each session of `stride train` and `stride train-serial` in a run directory.
//! - [`keep`]: [`keep::keep_run`], the compact copy of a run for `docs/results/<run>/`
//!   (`stride results keep`): `config.toml`, every Nth row of `updates.csv` plus the last,
//!   `episodes-summary.csv` (one row per million env steps), the closing evaluation's JSON
//!   and `train-summary.json`, and `kept.json` saying how it was made.
//! - [`table`]: [`table::results_table`], the markdown table of groups of runs, full or kept
//!   (`stride results table`).
//! - [`readme`]: the `<!-- results table: ARGS -->` and `<!-- results plot: ARGS -->` blocks
//!   of a markdown file, found and rewritten (`stride results readme`).

pub mod keep;
pub mod readme;
pub mod summary;
pub mod table;

use std::path::PathBuf;

use crate::plot::PlotError;

/// Errors of keeping, tabulating and regenerating results.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// The directory given does not exist or is not a directory.
    #[error("{path}: no such directory")]
    NoDir {
        /// The path given.
        path: PathBuf,
    },
    /// A directory that lacks a file every run directory (or kept copy) holds.
    #[error(
        "{path} is not a run directory: it has no {missing} (a run directory holds config.toml, \
         updates.csv and episodes.csv; a kept copy config.toml, updates.csv and \
         episodes-summary.csv)"
    )]
    NotARun {
        /// The directory.
        path: PathBuf,
        /// The file it lacks.
        missing: &'static str,
    },
    /// `--out` names the run directory itself, or another full run directory.
    #[error(
        "{path} is a run directory (it holds episodes.csv, or is the run being kept): give \
         --out a directory of its own, e.g. docs/results/<run>"
    )]
    OutIsARun {
        /// The output directory.
        path: PathBuf,
    },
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
    /// A CSV file of the run that does not parse, or holds no rows.
    #[error(transparent)]
    Csv(#[from] PlotError),
    /// Writing a file atomically failed.
    #[error(transparent)]
    Write(#[from] stride_learner::Error),
    /// A row spacing or bucket size of 0.
    #[error("{what} must be at least 1")]
    Zero {
        /// Which setting.
        what: &'static str,
    },
    /// A table group that cannot be tabulated.
    #[error("group {label:?}: {what}")]
    BadGroup {
        /// The group's label.
        label: String,
        /// What is wrong with it.
        what: &'static str,
    },
    /// A results marker that does not parse or is not closed.
    #[error("{path}:{line}: {what}")]
    Marker {
        /// The markdown file.
        path: PathBuf,
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        what: String,
    },
}

/// Reads a whole file, naming it in the error.
fn read_text(path: &std::path::Path) -> Result<String, ResultsError> {
    std::fs::read_to_string(path).map_err(|source| ResultsError::Io {
        path: path.to_path_buf(),
        source,
    })
}
