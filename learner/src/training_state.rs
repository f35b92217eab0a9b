//! The training state a checkpoint holds, owned here so that the service (which produces it)
//! and the run directories (which write and read it) both depend on this module rather than
//! on each other: [`AssemblerState`], what training needs to continue exactly, and [`Books`],
//! the counters that let a resumed learner report the run as a whole.

use std::collections::BTreeMap;

use stride_common::policy::PolicyBundle;

use crate::ppo::OptimizerState;

/// What a checkpoint keeps of the service's batch assembler between updates (when no batch is being
/// filled): enough to continue training exactly where it stopped.
#[derive(Clone, Debug, PartialEq)]
pub struct AssemblerState {
    /// Policy, version and normalisation statistics.
    pub bundle: PolicyBundle,
    /// Adam, the shuffling generator and the update count.
    pub optimizer: OptimizerState,
    /// Env steps trained on.
    pub env_steps: u64,
    /// Reward scaling's discounted-return streams, by actor (reproducible rounds keep one
    /// per env slot under the round's actor id).
    pub return_streams: BTreeMap<u64, Vec<f64>>,
}

/// The counters a checkpoint keeps so that a resumed learner reports the run as a whole:
/// steps, updates, the recent episodes, update time, and the next actor id (so actors that
/// join after a resume get fresh seed ranges).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Books {
    /// Env steps trained on.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Episodes finished in the whole run.
    pub episodes_total: u64,
    /// The last episodes of the status window (`EPISODE_WINDOW` in `service/board.rs`):
    /// (return, length), oldest first.
    pub recent_episodes: Vec<(f64, u32)>,
    /// Seconds spent in updates.
    pub update_seconds_total: f64,
    /// The id the next actor to register gets.
    pub next_actor_id: u64,
}
