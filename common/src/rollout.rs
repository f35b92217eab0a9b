//! Rollout fragments: the experience an actor sends the learner, and its validation.

pub use crate::env::EpisodeSummary;
use crate::env::Outcome;

/// `num_steps` consecutive steps of each of `num_envs` env copies, all acted by one policy
/// version. Arrays are flat, step-major: element (t, e, i) of a `[num_steps, num_envs, dim]`
/// array is at `(t * num_envs + e) * dim + i`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fragment {
    /// The sending actor.
    pub actor_id: u64,
    /// Position in the actor's stream: 0, 1, 2, ... without gaps or repeats.
    pub sequence: u64,
    /// The policy version that chose the actions.
    pub policy_version: u64,
    /// Env copies.
    pub num_envs: usize,
    /// Steps per env copy.
    pub num_steps: usize,
    /// Raw observations the actions were taken on, `[num_steps, num_envs, obs_dim]`.
    pub observations: Vec<f32>,
    /// Raw Gaussian samples (the env clips them), `[num_steps, num_envs, act_dim]`.
    pub actions: Vec<f32>,
    /// Log-probabilities of the raw samples under the acting policy, `[num_steps, num_envs]`.
    pub log_probs: Vec<f32>,
    /// Raw rewards, `[num_steps, num_envs]`.
    pub rewards: Vec<f32>,
    /// The episode ended by itself at this step, `[num_steps, num_envs]`.
    pub terminated: Vec<bool>,
    /// The episode hit the time limit at this step, `[num_steps, num_envs]`.
    pub truncated: Vec<bool>,
    /// The true last observation of each episode truncated (and not terminated) here.
    pub final_observations: Vec<FinalObservation>,
    /// The observation after the last step, `[num_envs, obs_dim]`.
    pub bootstrap_observations: Vec<f32>,
    /// Episodes that finished in this fragment.
    pub episodes: Vec<EpisodeSummary>,
    /// Reproducible mode: the env slot of each env column (empty otherwise).
    pub slots: Vec<u32>,
    /// Env frames the fragment's steps took, summed over its copies: each step is one
    /// decision, applied for the policy's action repeat (fewer frames where an episode
    /// ended). 0 reads as one frame per step (see [`Fragment::frames`]).
    pub env_frames: u64,
}

/// The true last observation of a truncated episode.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalObservation {
    /// Step within the fragment.
    pub step: usize,
    /// Env column.
    pub env: usize,
    /// The observation.
    pub observation: Vec<f32>,
}

/// Why a fragment is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FragmentError {
    /// An array's length, an index or a count does not fit the declared shape.
    #[error("bad shape: {0}")]
    BadShape(String),
    /// A value is NaN or infinite.
    #[error("non-finite value: {0}")]
    NonFinite(String),
}

impl Fragment {
    /// Env steps in the fragment (`usize::MAX` if the declared shape overflows; such a
    /// fragment never passes [`Fragment::validate`]).
    pub fn steps(&self) -> usize {
        self.num_steps.saturating_mul(self.num_envs)
    }

    /// Env frames in the fragment: `env_frames`, or one per step when it is 0 (a fragment
    /// from a sender that does not count frames).
    pub fn frames(&self) -> u64 {
        if self.env_frames == 0 {
            self.steps() as u64
        } else {
            self.env_frames
        }
    }

    /// The steps (`t · num_envs + k`) at which an episode ended that way: the i-th end
    /// (terminated or truncated) of env column k is the i-th of the column's episode
    /// summaries, in the order the sampler records them. Ends without a summary (a malformed
    /// fragment) count as no outcome.
    pub fn ends_with(&self, outcome: Outcome) -> Vec<usize> {
        let ne = self.num_envs;
        let mut found = Vec::new();
        for k in 0..ne {
            let mut summaries = self.episodes.iter().filter(|e| e.env == k);
            let ends = (0..self.num_steps).map(|t| t * ne + k).filter(|&i| {
                self.terminated.get(i) == Some(&true) || self.truncated.get(i) == Some(&true)
            });
            for i in ends {
                match summaries.next() {
                    Some(e) if e.outcome == outcome => found.push(i),
                    Some(_) => {}
                    None => break,
                }
            }
        }
        found.sort_unstable();
        found
    }

    /// Checks every shape and value against the env's dimensions: array lengths, indices of
    /// final observations and episodes, one final observation per truncated-only step, and
    /// finiteness of all floats.
    pub fn validate(
        &self,
        obs_dim: usize,
        act_dim: usize,
        max_steps: usize,
    ) -> Result<(), FragmentError> {
        let bad = |msg: String| Err(FragmentError::BadShape(msg));
        if self.num_envs == 0 || self.num_steps == 0 {
            return bad(format!(
                "num_envs {} and num_steps {} must both be positive",
                self.num_envs, self.num_steps
            ));
        }
        // Declared counts come from the wire: multiply them without overflowing.
        let Some(n) = self.num_steps.checked_mul(self.num_envs) else {
            return bad(format!(
                "{} steps of {} envs are more env steps than can be addressed",
                self.num_steps, self.num_envs
            ));
        };
        if n > max_steps {
            return bad(format!(
                "{n} env steps exceed the limit of {max_steps} per fragment"
            ));
        }
        for (name, got, expected) in [
            (
                "observations",
                self.observations.len(),
                n.checked_mul(obs_dim),
            ),
            ("actions", self.actions.len(), n.checked_mul(act_dim)),
            ("log_probs", self.log_probs.len(), Some(n)),
            ("rewards", self.rewards.len(), Some(n)),
            ("terminated", self.terminated.len(), Some(n)),
            ("truncated", self.truncated.len(), Some(n)),
            (
                "bootstrap_observations",
                self.bootstrap_observations.len(),
                self.num_envs.checked_mul(obs_dim),
            ),
        ] {
            if Some(got) != expected {
                let expected =
                    expected.map_or_else(|| "more than can be addressed".into(), |e| e.to_string());
                return bad(format!("{name} has {got} values, expected {expected}"));
            }
        }
        let most = (n as u64).saturating_mul(crate::policy::MAX_STACK_OR_REPEAT as u64);
        if self.env_frames != 0 && !(n as u64..=most).contains(&self.env_frames) {
            return bad(format!(
                "{} env frames for {n} steps (each step is 1 to {} frames)",
                self.env_frames,
                crate::policy::MAX_STACK_OR_REPEAT
            ));
        }
        if !self.slots.is_empty() && self.slots.len() != self.num_envs {
            return bad(format!(
                "{} slots for {} envs",
                self.slots.len(),
                self.num_envs
            ));
        }
        let mut needs_final = vec![false; n];
        for (k, flag) in needs_final.iter_mut().enumerate() {
            *flag = self.truncated[k] && !self.terminated[k];
        }
        for f in &self.final_observations {
            if f.step >= self.num_steps || f.env >= self.num_envs {
                return bad(format!(
                    "final observation at step {} env {} is out of range",
                    f.step, f.env
                ));
            }
            if f.observation.len() != obs_dim {
                return bad(format!(
                    "final observation has {} values, expected {obs_dim}",
                    f.observation.len()
                ));
            }
            let k = f.step * self.num_envs + f.env;
            if !needs_final[k] {
                return bad(format!(
                    "final observation at step {} env {} where no episode was truncated (or a duplicate)",
                    f.step, f.env
                ));
            }
            needs_final[k] = false;
        }
        if let Some(k) = needs_final.iter().position(|&missing| missing) {
            return bad(format!(
                "no final observation for the truncation at step {} env {}",
                k / self.num_envs,
                k % self.num_envs
            ));
        }
        for e in &self.episodes {
            if e.env >= self.num_envs {
                return bad(format!(
                    "episode in env column {} of {}",
                    e.env, self.num_envs
                ));
            }
            if !e.episode_return.is_finite() || !e.final_x.is_finite() {
                return Err(FragmentError::NonFinite(format!(
                    "episode summary in env {}",
                    e.env
                )));
            }
        }
        let floats = [
            ("observations", &self.observations),
            ("actions", &self.actions),
            ("log_probs", &self.log_probs),
            ("rewards", &self.rewards),
            ("bootstrap_observations", &self.bootstrap_observations),
        ];
        for (name, values) in floats {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(FragmentError::NonFinite(format!(
                    "{name}[{i}] = {}",
                    values[i]
                )));
            }
        }
        for f in &self.final_observations {
            if f.observation.iter().any(|v| !v.is_finite()) {
                return Err(FragmentError::NonFinite(format!(
                    "final observation at step {} env {}",
                    f.step, f.env
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn valid() -> Fragment {
        let (envs, steps, obs, act) = (2, 3, 24, 4);
        let n = envs * steps;
        let mut truncated = vec![false; n];
        truncated[2 * envs + 1] = true;
        Fragment {
            actor_id: 1,
            sequence: 0,
            policy_version: 0,
            num_envs: envs,
            num_steps: steps,
            observations: vec![0.1; n * obs],
            actions: vec![0.2; n * act],
            log_probs: vec![-1.0; n],
            rewards: vec![0.5; n],
            terminated: vec![false; n],
            truncated,
            final_observations: vec![FinalObservation {
                step: 2,
                env: 1,
                observation: vec![0.0; obs],
            }],
            bootstrap_observations: vec![0.0; envs * obs],
            episodes: vec![],
            slots: vec![],
            env_frames: 0,
        }
    }

    #[test]
    fn frames_count_env_frames_and_are_range_checked() {
        let mut f = valid();
        assert_eq!(
            (f.frames(), f.validate(24, 4, 6)),
            (6, Ok(())),
            "0 reads as 1 a step"
        );
        f.env_frames = 11;
        assert_eq!((f.frames(), f.validate(24, 4, 6)), (11, Ok(())));
        for bad in [5, 6 * 16 + 1] {
            f.env_frames = bad;
            assert!(f.validate(24, 4, 6).is_err(), "{bad} frames for 6 steps");
        }
    }

    #[test]
    fn ends_are_matched_to_their_episode_summaries_column_by_column() {
        use crate::env::Outcome;
        let summary = |env: usize, outcome: Outcome| EpisodeSummary {
            env,
            seed: 0,
            episode_return: 0.0,
            length: 1,
            outcome,
            final_x: 0.0,
        };
        // 2 envs x 4 steps: env 0 falls at step 0 and finishes at step 2; env 1 falls at step
        // 1 and hits the time limit at step 3.
        let (ne, t) = (2, 4);
        let mut f = Fragment {
            num_envs: ne,
            num_steps: t,
            terminated: vec![false; ne * t],
            truncated: vec![false; ne * t],
            ..Fragment::default()
        };
        for (step, env, term) in [(0, 0, true), (2, 0, true), (1, 1, true), (3, 1, false)] {
            if term {
                f.terminated[step * ne + env] = true;
            } else {
                f.truncated[step * ne + env] = true;
            }
        }
        f.episodes = vec![
            summary(0, Outcome::Fell),
            summary(1, Outcome::Fell),
            summary(0, Outcome::Finished),
            summary(1, Outcome::TimeLimit),
        ];
        assert_eq!(f.ends_with(Outcome::Fell), [0, 3]);
        assert_eq!(f.ends_with(Outcome::Finished), [4]);
        assert_eq!(f.ends_with(Outcome::TimeLimit), [7]);
        f.episodes.truncate(1);
        assert_eq!(f.ends_with(Outcome::Fell), [0], "ends without a summary");
    }

    #[test]
    fn a_well_formed_fragment_passes() {
        assert_eq!(valid().validate(24, 4, 1000), Ok(()));
    }

    #[test]
    fn each_kind_of_damage_is_named() {
        let check = |f: Fragment, expect: &str| {
            let err = f.validate(24, 4, 1000).expect_err(expect);
            assert!(err.to_string().contains(expect), "{err} lacks {expect}");
        };
        let mut f = valid();
        f.actions.pop();
        check(f, "actions has 23 values");
        let mut f = valid();
        f.rewards[3] = f32::NAN;
        check(f, "rewards[3]");
        let mut f = valid();
        f.final_observations.clear();
        check(f, "no final observation for the truncation at step 2 env 1");
        let mut f = valid();
        f.final_observations[0].env = 0;
        check(f, "where no episode was truncated");
        let mut f = valid();
        f.num_steps = 0;
        check(f, "must both be positive");
    }

    #[test]
    fn oversized_fragments_are_refused() {
        let err = valid().validate(24, 4, 5).expect_err("6 steps > 5");
        assert!(matches!(err, FragmentError::BadShape(m) if m.contains("exceed the limit")));
    }
}
