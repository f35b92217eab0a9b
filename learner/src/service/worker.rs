//! The update thread: a dedicated OS thread (never the async runtime) that takes accepted
//! fragments from a bounded channel, feeds the [`BatchAssembler`], runs PPO updates and
//! publishes each new version to the weights broadcast, the books and an optional checkpoint.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use stride_common::rollout::Fragment;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tracing::{error, info, warn};

use super::batcher::{BatchAssembler, Verdict};
use super::board::UpdateReport;
use super::state::{Published, Shared};
use crate::error::Error;

/// A message to the update thread.
#[derive(Debug)]
pub enum Work {
    /// A fragment that passed admission.
    Fragment(Box<Fragment>),
    /// An actor deregistered; its reward-scaling streams can go.
    ActorLeft(u64),
    /// Finish: the service has stopped.
    Stop,
}

/// Starts the update thread. It runs until [`Work::Stop`] arrives or every sender is gone;
/// once `stop` is cancelled it discards queued fragments instead of training on them. A
/// failed update cancels `stop` (so the server shuts down) and is the thread's result.
pub fn spawn(
    assembler: BatchAssembler,
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Work>,
    stop: CancellationToken,
    checkpoint: Option<PathBuf>,
) -> std::io::Result<JoinHandle<Result<(), Error>>> {
    std::thread::Builder::new()
        .name("stride-update".into())
        .spawn(move || {
            let result = run(assembler, &shared, rx, &stop, checkpoint.as_deref());
            if let Err(e) = &result {
                error!("update thread failed, stopping the learner: {e}");
                stop.cancel();
            }
            result
        })
}

fn run(
    mut asm: BatchAssembler,
    shared: &Shared,
    mut rx: mpsc::Receiver<Work>,
    stop: &CancellationToken,
    checkpoint: Option<&Path>,
) -> Result<(), Error> {
    while let Some(work) = rx.blocking_recv() {
        let f = match work {
            Work::Stop => break,
            Work::ActorLeft(id) => {
                asm.forget_actor(id);
                continue;
            }
            Work::Fragment(f) => f,
        };
        if stop.is_cancelled() || asm.finished() {
            continue;
        }
        match asm.add(&f) {
            Ok(Verdict::Accepted { steps, lag }) => {
                shared
                    .board()
                    .record_accepted(f.actor_id, steps, lag, &f.episodes, Instant::now());
            }
            Ok(Verdict::Stale { lag }) => shared.board().record_stale(f.actor_id, lag),
            // Admission validated the fragment, so this is a bug, not bad input: skip the
            // fragment rather than stop training.
            Err(e) => {
                error!(
                    actor = f.actor_id,
                    sequence = f.sequence,
                    "fragment skipped: {e}"
                );
                continue;
            }
        }
        if asm.ready() {
            let started = Instant::now();
            let stats = asm.update()?;
            let seconds = started.elapsed().as_secs_f64();
            let bundle = asm.bundle();
            let bytes = Arc::new(bundle.to_bytes());
            let version = bundle.version;
            // The books move first, so an actor that receives the new weights is never told
            // its fragments come from the future.
            shared
                .board()
                .record_update(version, UpdateReport { stats, seconds });
            shared.weights.send_replace(Published {
                version,
                bytes: Arc::clone(&bytes),
            });
            info!(
                version,
                env_steps = asm.env_steps(),
                seconds,
                policy_loss = stats.policy_loss,
                value_loss = stats.value_loss,
                approx_kl = stats.approx_kl,
                "published weights"
            );
            if let Some(path) = checkpoint
                && let Err(e) = write_atomically(path, &bytes)
            {
                warn!(path = %path.display(), "cannot write checkpoint: {e}");
            }
        }
        if asm.finished() {
            shared.board().set_finished();
            info!(
                env_steps = asm.env_steps(),
                "step budget reached; training finished"
            );
        }
    }
    Ok(())
}

/// Writes `bytes` next to `path` and renames it into place, so readers never see half a file.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoints_replace_the_file_whole() {
        let dir = std::env::temp_dir().join(format!("stride-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("latest.bundle");
        write_atomically(&path, b"first").expect("write");
        write_atomically(&path, b"second").expect("write");
        assert_eq!(std::fs::read(&path).expect("read"), b"second");
        assert!(!dir.join("latest.bundle.tmp").exists());
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
