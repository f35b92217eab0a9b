//! The training state a checkpoint holds, owned here so that the service (which produces it)
//! and the run directories (which write and read it) both depend on this module rather than
//! on each other: [`AssemblerState`], what training needs to continue exactly, [`Books`],
//! the counters that let a resumed learner report the run as a whole, and [`InitFrom`], what
//! a fresh run takes over from a trained policy.

use std::collections::BTreeMap;

use stride_common::policy::PolicyBundle;
use stride_common::rollout::EpisodeSummary;

use crate::ppo::OptimizerState;

/// Episodes in the window of recent episodes (status, `best` checkpoints).
pub const EPISODE_WINDOW: usize = 100;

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

/// What a fresh run takes over from a trained policy (`--init-from`, fine-tuning): its weights
/// and log-std, its observation statistics (resetting them under a trained policy is a known
/// cause of collapse) and its return statistics, and optionally its optimiser's moments. The
/// run's own version, step count, step budget, seeds and schedules start afresh.
#[derive(Clone, Debug, PartialEq)]
pub struct InitFrom {
    /// The policy and its normalisation statistics.
    pub bundle: PolicyBundle,
    /// Adam's steps and moments to keep; `None` starts the optimiser fresh.
    pub optimizer: Option<OptimizerState>,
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
    /// The last [`EPISODE_WINDOW`] episodes:
    /// (return, length), oldest first.
    pub recent_episodes: Vec<(f64, u32)>,
    /// Seconds spent in updates.
    pub update_seconds_total: f64,
    /// The id the next actor to register gets.
    pub next_actor_id: u64,
}

impl Books {
    /// Books finished episodes: the run's count and the window of recent ones.
    pub fn book_episodes(&mut self, episodes: &[EpisodeSummary]) {
        self.episodes_total += episodes.len() as u64;
        self.recent_episodes
            .extend(episodes.iter().map(|e| (e.episode_return, e.length)));
        let excess = self.recent_episodes.len().saturating_sub(EPISODE_WINDOW);
        self.recent_episodes.drain(..excess);
    }

    /// Mean return and mean length of the recent episodes, if there are any.
    pub fn recent_means(&self) -> Option<(f64, f64)> {
        let n = self.recent_episodes.len();
        (n > 0).then(|| {
            let (ret, len) = self
                .recent_episodes
                .iter()
                .fold((0.0, 0.0), |(r, l), &(er, el)| (r + er, l + f64::from(el)));
            (ret / n as f64, len / n as f64)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::Outcome;

    fn episode(episode_return: f64, length: u32) -> EpisodeSummary {
        EpisodeSummary {
            env: 0,
            seed: 0,
            episode_return,
            length,
            outcome: Outcome::TimeLimit,
            final_x: 0.0,
        }
    }

    #[test]
    fn the_window_keeps_the_last_episodes_and_the_total_counts_all() {
        let mut books = Books::default();
        assert_eq!(books.recent_means(), None);
        let first: Vec<_> = (0..EPISODE_WINDOW).map(|_| episode(-100.0, 10)).collect();
        books.book_episodes(&first);
        books.book_episodes(&[episode(50.0, 30), episode(150.0, 50)]);
        assert_eq!(books.episodes_total, EPISODE_WINDOW as u64 + 2);
        assert_eq!(books.recent_episodes.len(), EPISODE_WINDOW);
        assert_eq!(books.recent_episodes.last(), Some(&(150.0, 50)));
        // 98 falls of -100 (length 10) and the two new episodes.
        let (mean_return, mean_length) = books.recent_means().expect("episodes");
        assert!((mean_return - (98.0 * -100.0 + 200.0) / 100.0).abs() < 1e-9);
        assert!((mean_length - (98.0 * 10.0 + 80.0) / 100.0).abs() < 1e-9);
    }
}
