//! Harness for stride's whole-system tests. The tests themselves are in `tests/tests/` and are
//! built as integration tests of the root package, which gives them the path of the real
//! `stride` binary; this crate holds what they share.
//!
//! Layout:
//! - [`Scratch`]: a temporary directory removed when dropped.
//! - [`run_stride`]: runs the binary to completion and captures its output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh temporary directory, removed on drop.
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// Creates `$TMPDIR/stride-e2e-<name>-<pid>`.
    pub fn new(name: &str) -> Scratch {
        let path = std::env::temp_dir().join(format!("stride-e2e-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path)
            .unwrap_or_else(|e| panic!("creating {}: {e}", path.display()));
        Scratch { path }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Runs `binary` with `args` and returns its output, panicking with both streams if it fails.
pub fn run_stride(binary: &str, args: &[&str]) -> Output {
    let output = Command::new(binary)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {binary}: {e}"));
    assert!(
        output.status.success(),
        "stride {args:?} failed ({}):\nstdout: {}\nstderr: {}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}
