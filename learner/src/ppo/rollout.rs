//! Rollout storage: a time-major buffer filled step by step, and the flat [`Batch`] the PPO
//! update consumes.

use super::gae::{GaeInputs, compute_gae};
use crate::error::Error;

/// Training samples with their advantages and returns, one row per env step. Row order does
/// not matter to the update (it shuffles).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Observations as the policy saw them (normalised), `len × obs_dim`.
    pub obs: Vec<f32>,
    /// Raw Gaussian samples that were taken (before the env's clipping), `len × act_dim`.
    pub actions: Vec<f32>,
    /// `log π_old(action | obs)` of the raw sample.
    pub log_probs: Vec<f32>,
    /// `V_old(obs)` at collection time.
    pub values: Vec<f32>,
    /// GAE advantages.
    pub advantages: Vec<f32>,
    /// Value targets (`advantage + value`).
    pub returns: Vec<f32>,
}

impl Batch {
    /// An empty batch for the given widths.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Self::default()
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the batch holds no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that every column has one entry (or row) per sample.
    pub fn validate(&self) -> Result<(), Error> {
        let n = self.len();
        for (what, got, want) in [
            ("obs", self.obs.len(), n * self.obs_dim),
            ("actions", self.actions.len(), n * self.act_dim),
            ("values", self.values.len(), n),
            ("advantages", self.advantages.len(), n),
            ("returns", self.returns.len(), n),
        ] {
            if got != want {
                return Err(Error::BadBatch(format!(
                    "{what} has {got} entries, {n} samples need {want}"
                )));
            }
        }
        Ok(())
    }

    /// Appends another batch's samples (e.g. rollouts from several actors).
    pub fn extend(&mut self, other: &Batch) -> Result<(), Error> {
        if (other.obs_dim, other.act_dim) != (self.obs_dim, self.act_dim) {
            return Err(Error::BadBatch(format!(
                "cannot join a {}x{} batch to a {}x{} one",
                other.obs_dim, other.act_dim, self.obs_dim, self.act_dim
            )));
        }
        other.validate()?;
        self.obs.extend_from_slice(&other.obs);
        self.actions.extend_from_slice(&other.actions);
        self.log_probs.extend_from_slice(&other.log_probs);
        self.values.extend_from_slice(&other.values);
        self.advantages.extend_from_slice(&other.advantages);
        self.returns.extend_from_slice(&other.returns);
        Ok(())
    }
}

/// One vectorised step as it goes into a [`Rollout`]; every slice has one entry (or row)
/// per env.
#[derive(Clone, Copy, Debug)]
pub struct RolloutStep<'a> {
    /// Observations the actions were taken in (normalised), `num_envs × obs_dim`.
    pub obs: &'a [f32],
    /// Raw sampled actions, `num_envs × act_dim`.
    pub actions: &'a [f32],
    /// Their log-probabilities.
    pub log_probs: &'a [f32],
    /// `V(obs)`.
    pub values: &'a [f32],
    /// Rewards (after any scaling).
    pub rewards: &'a [f32],
    /// Episode ended in a terminal state.
    pub terminated: &'a [bool],
    /// Episode hit the time limit.
    pub truncated: &'a [bool],
    /// Value of the true final observation where truncated (anything elsewhere).
    pub final_values: &'a [f32],
}

/// A time-major rollout buffer for `num_envs` envs.
#[derive(Clone, Debug)]
pub struct Rollout {
    num_envs: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_values: Vec<f32>,
}

impl Rollout {
    /// An empty buffer with room for `num_steps` steps.
    pub fn new(num_envs: usize, num_steps: usize, obs_dim: usize, act_dim: usize) -> Self {
        let cap = num_envs * num_steps;
        Self {
            num_envs,
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(cap * obs_dim),
            actions: Vec::with_capacity(cap * act_dim),
            log_probs: Vec::with_capacity(cap),
            values: Vec::with_capacity(cap),
            rewards: Vec::with_capacity(cap),
            terminated: Vec::with_capacity(cap),
            truncated: Vec::with_capacity(cap),
            final_values: Vec::with_capacity(cap),
        }
    }

    /// Steps stored so far.
    pub fn steps(&self) -> usize {
        self.rewards.len() / self.num_envs.max(1)
    }

    /// Forgets all steps, keeping the allocation.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.values.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.final_values.clear();
    }

    /// Appends one vectorised step.
    pub fn push(&mut self, s: &RolloutStep<'_>) -> Result<(), Error> {
        let n = self.num_envs;
        for (what, got, want) in [
            ("obs", s.obs.len(), n * self.obs_dim),
            ("actions", s.actions.len(), n * self.act_dim),
            ("log_probs", s.log_probs.len(), n),
            ("values", s.values.len(), n),
            ("rewards", s.rewards.len(), n),
            ("terminated", s.terminated.len(), n),
            ("truncated", s.truncated.len(), n),
            ("final_values", s.final_values.len(), n),
        ] {
            if got != want {
                return Err(Error::BadBatch(format!(
                    "step {what} has {got} entries, {n} envs need {want}"
                )));
            }
        }
        self.obs.extend_from_slice(s.obs);
        self.actions.extend_from_slice(s.actions);
        self.log_probs.extend_from_slice(s.log_probs);
        self.values.extend_from_slice(s.values);
        self.rewards.extend_from_slice(s.rewards);
        self.terminated.extend_from_slice(s.terminated);
        self.truncated.extend_from_slice(s.truncated);
        self.final_values.extend_from_slice(s.final_values);
        Ok(())
    }

    /// Runs GAE with `last_values = V(obs after the last step)` and returns the flat batch.
    pub fn finish(&self, last_values: &[f32], gamma: f32, lambda: f32) -> Result<Batch, Error> {
        let len = self.rewards.len();
        if len == 0 {
            return Err(Error::BadBatch("rollout is empty".into()));
        }
        let mut advantages = vec![0.0; len];
        let mut returns = vec![0.0; len];
        let inp = GaeInputs {
            num_envs: self.num_envs,
            rewards: &self.rewards,
            values: &self.values,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_values: &self.final_values,
            last_values,
        };
        compute_gae(&inp, gamma, lambda, &mut advantages, &mut returns)?;
        Ok(Batch {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            obs: self.obs.clone(),
            actions: self.actions.clone(),
            log_probs: self.log_probs.clone(),
            values: self.values.clone(),
            advantages,
            returns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_finish_and_extend_keep_rows_aligned() {
        let mut r = Rollout::new(2, 3, 1, 1);
        for t in 0..3 {
            let x = t as f32;
            r.push(&RolloutStep {
                obs: &[x, x + 0.5],
                actions: &[-x, -x - 0.5],
                log_probs: &[0.1, 0.2],
                values: &[0.0, 0.0],
                rewards: &[1.0, 2.0],
                terminated: &[false, t == 1],
                truncated: &[false, false],
                final_values: &[0.0, 0.0],
            })
            .expect("shapes");
        }
        assert_eq!(r.steps(), 3);
        let b = r.finish(&[0.0, 0.0], 1.0, 1.0).expect("shapes");
        b.validate().expect("consistent");
        assert_eq!(b.obs, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5]);
        // With γ = λ = 1 and zero values the advantage is the reward-to-go within the episode.
        assert_eq!(b.advantages, vec![3.0, 4.0, 2.0, 2.0, 1.0, 2.0]);
        let mut joined = Batch::new(1, 1);
        joined.extend(&b).expect("same widths");
        joined.extend(&b).expect("same widths");
        assert_eq!(joined.len(), 12);
        assert!(joined.extend(&Batch::new(2, 1)).is_err());
        let bad = RolloutStep {
            obs: &[0.0],
            actions: &[0.0, 0.0],
            log_probs: &[0.0, 0.0],
            values: &[0.0, 0.0],
            rewards: &[0.0, 0.0],
            terminated: &[false, false],
            truncated: &[false, false],
            final_values: &[0.0, 0.0],
        };
        assert!(r.push(&bad).is_err());
        r.clear();
        assert!(r.finish(&[0.0, 0.0], 1.0, 1.0).is_err());
    }
}
