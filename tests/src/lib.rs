//! Harness for stride's whole-system tests. The tests themselves are in `tests/tests/` and are
//! built as integration tests of the root package, which gives them the path of the real
//! `stride` binary; this crate holds what they share.
//!
//! Layout:
//! - [`Scratch`]: a temporary directory removed when dropped.
//! - [`run_stride`]: runs the binary to completion and captures its output.
//! - [`Process`]: a long-running child (learner, actor) killed when dropped.
//! - [`TINY_CONFIG`]: a training config small enough for tests.
//! - [`cluster`]: status queries and polling against a running learner, free ports, and
//!   [`cluster::TwoHosts`], two network namespaces whose link can be cut.
//! - [`paced`]: paced synthetic actors, each emulating an actor machine of a given stepping
//!   speed, for the scaling benchmark.
//! - [`procfs`]: a process's resident memory and per-thread CPU time from `/proc`.
//! - [`relay`]: a TCP relay that delays each direction by a fixed one-way delay.
//! - [`synthetic`]: synthetic actors (gRPC clients streaming random valid fragments) for
//!   load tests.
//! - [`tfrecord`]: an independent reader of TensorBoard event files.

pub mod cluster;
pub mod paced;
pub mod procfs;
pub mod relay;
pub mod synthetic;
pub mod tfrecord;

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

    /// Writes `contents` to `name` inside the directory and returns the file's path as a
    /// string, ready to pass on a command line.
    pub fn write(&self, name: &str, contents: &str) -> String {
        let path = self.path.join(name);
        std::fs::write(&path, contents)
            .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        path.to_str()
            .unwrap_or_else(|| panic!("{} is not UTF-8", path.display()))
            .to_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Column `column` (0 = version, 1 = env_steps) of every row of `run`'s updates.csv, read as
/// integers; panics naming the row that has none.
pub fn updates_column(run: &Path, column: usize) -> Vec<u64> {
    let updates = std::fs::read_to_string(run.join("updates.csv")).expect("updates.csv");
    updates
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .nth(column)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("updates.csv row {l:?} has no integer column {column}"))
        })
        .collect()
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

/// A small training config for whole-system tests: 4 envs x 64 steps per update (256 samples),
/// one epoch, and a budget large enough that the run never finishes on its own.
pub const TINY_CONFIG: &str = r#"
env_id = "BipedalWalker-v3"
seed = 7
total_timesteps = 1_000_000_000
num_envs = 4
num_steps = 64

[policy]
hidden_sizes = [16, 16]
log_std_init = 0.0

[ppo]
gamma = 0.99
gae_lambda = 0.95
n_epochs = 1
minibatch_size = 64
learning_rate = 3e-4
anneal_lr = false
clip_range = 0.2
anneal_clip_range = false
normalize_advantage = true
ent_coef = 0.0
vf_coef = 0.5
max_grad_norm = 0.5
adam_eps = 1e-5

[normalize]
obs = true
reward = true
clip_obs = 10.0
clip_reward = 10.0
epsilon = 1e-8
"#;

/// A child process killed (SIGKILL) when dropped, so a failing test leaves nothing running.
pub struct Process {
    /// The child.
    pub child: std::process::Child,
}

impl Process {
    /// Starts `binary args` with `envs` set, stdout piped, stderr inherited.
    pub fn start(binary: &str, args: &[&str], envs: &[(&str, &str)]) -> Process {
        let mut command = Command::new(binary);
        command.args(args).stdout(std::process::Stdio::piped());
        for (k, v) in envs {
            command.env(k, v);
        }
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("starting {binary} {args:?}: {e}"));
        Process { child }
    }

    /// Reads stdout lines until one starts with `prefix` and returns the rest of it.
    pub fn wait_for_line(&mut self, prefix: &str) -> String {
        use std::io::BufRead;
        let stdout = self.child.stdout.take().expect("stdout is piped");
        let mut lines = std::io::BufReader::new(stdout).lines();
        let found = lines
            .by_ref()
            .map_while(Result::ok)
            .find_map(|l| l.strip_prefix(prefix).map(str::to_owned))
            .unwrap_or_else(|| panic!("the process never printed {prefix:?}"));
        // Keep draining so the child never blocks on a full pipe.
        std::thread::spawn(move || lines.for_each(drop));
        found
    }

    /// Waits for a learner's "learner listening on ADDR" line and returns ADDR (host:port).
    pub fn learner_address(&mut self) -> String {
        self.wait_for_line("learner listening on ")
            .trim()
            .to_owned()
    }

    /// [`Process::learner_address`] as a plain-text URL, `http://ADDR`.
    pub fn learner_url(&mut self) -> String {
        format!("http://{}", self.learner_address())
    }

    /// Sends `signal` (e.g. "TERM", "KILL") with kill(1).
    pub fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .args([format!("-{signal}"), self.child.id().to_string()])
            .status()
            .expect("running kill");
        assert!(status.success(), "kill -{signal} failed");
    }

    /// Sends SIGTERM and asserts that the process exits with status 0 within `within`
    /// (`what` names it in the failure message).
    pub fn terminate(&mut self, what: &str, within: std::time::Duration) {
        self.signal("TERM");
        let status = self
            .wait_timeout(within)
            .unwrap_or_else(|| panic!("{what} still running {within:?} after SIGTERM"));
        assert!(status.success(), "{what} exit status {status}");
    }

    /// Waits up to `timeout` for the process to exit and returns its status.
    pub fn wait_timeout(
        &mut self,
        timeout: std::time::Duration,
    ) -> Option<std::process::ExitStatus> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            if std::time::Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
