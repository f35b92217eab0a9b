//! What the RPC handlers, the auth check and the update thread share: the books behind one
//! mutex, the weights broadcast, and the env the learner trains.

use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tonic::Status;
use tracing::warn;

use super::board::Board;
use super::reject::Rejection;
use stride_common::env::EnvConfig;

/// A published policy version: the encoded bundle, shared by every subscriber.
#[derive(Clone, Debug)]
pub struct Published {
    /// Policy version.
    pub version: u64,
    /// [`stride_common::policy::PolicyBundle::to_bytes`] of that version.
    pub bytes: Arc<Vec<u8>>,
    /// How actors' envs start episodes while acting it
    /// ([`crate::ppo::BatchAssembler::variation`]).
    pub variation: stride_common::env::Variation,
}

/// Settings the handlers need at every call.
#[derive(Clone, Debug)]
pub struct Settings {
    /// The env actors step.
    pub env: EnvConfig,
    /// The run's master seed (seed ranges, sampling seeds).
    pub seed: u64,
    /// Steps per env in one fragment.
    pub fragment_steps: u32,
    /// Observations the policy stacks: a fragment's observations are that many env
    /// observations wide.
    pub obs_stack: usize,
    /// Fragments older than this many versions are dropped.
    pub max_policy_lag: u64,
    /// Largest weights chunk.
    pub weights_chunk_bytes: usize,
    /// Reproducible mode: the number of env slots; 0 in the ordinary mode.
    pub num_slots: u32,
    /// Whether actors wait for a new version after each fragment (reproducible or
    /// preempting rounds).
    pub synchronous: bool,
    /// Sessions of this run before this one (0 for a fresh run): reproducible mode's slot
    /// seeds depend on it, so a resumed run meets new episodes.
    pub generation: u64,
    /// Env steps that may wait for the update thread; see [`Shared::reserve_queue`].
    pub queue_steps: u32,
}

/// State shared by all tasks of one learner.
#[derive(Debug)]
pub struct Shared {
    /// Fixed settings.
    pub settings: Settings,
    board: Mutex<Board>,
    /// The newest policy; subscribers see only the latest value, so slow ones skip versions.
    pub weights: watch::Sender<Published>,
    /// Permits for env steps queued for the update thread.
    queue: Arc<Semaphore>,
}

impl Shared {
    /// Shared state around fresh books and the initial weights.
    pub fn new(settings: Settings, board: Board, initial: Published) -> Self {
        Self {
            queue: Arc::new(Semaphore::new(settings.queue_steps as usize)),
            settings,
            board: Mutex::new(board),
            weights: watch::Sender::new(initial),
        }
    }

    /// Waits until `steps` env steps (at most `queue_steps`, so one large fragment never
    /// waits forever) fit the update thread's queue, and holds that room until the permit
    /// is dropped: the update thread drops it once it has taken the fragment in. An upload
    /// that waits here slows its actor through HTTP/2 flow control, so actors never run
    /// further ahead of the learner than the queue (plus their own small buffers) allows,
    /// instead of stepping fragments that would go stale before they are used.
    pub async fn reserve_queue(&self, steps: u64) -> OwnedSemaphorePermit {
        let want = steps.clamp(1, u64::from(self.settings.queue_steps.max(1))) as u32;
        Arc::clone(&self.queue)
            .acquire_many_owned(want)
            .await
            .expect("the queue semaphore is never closed")
    }

    /// The books. Critical sections are short and never span an `.await`. A panic while the
    /// lock was held leaves counters at worst half-updated, so a poisoned lock is still used.
    pub fn board(&self) -> MutexGuard<'_, Board> {
        self.board
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Refuses a request: counts it under its reason, logs it, and returns the status to
    /// send. Every refusal of the service goes through here.
    pub fn refuse(&self, r: Rejection) -> Status {
        self.board().count(&r);
        warn!(code = ?r.code(), "refused: {r}");
        Status::from(r)
    }
}
