//! [`FragmentBuilder`]: turns a run of vectorised env steps into a [`Fragment`] that passes
//! [`Fragment::validate`], numbering fragments 0, 1, 2, ... per registration.

use crate::env::PolicyStep;
use crate::rollout::{FinalObservation, Fragment, FragmentError};

/// The inputs of one step of all env copies: what the policy saw and did, and what the env
/// answered.
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<'a> {
    /// Raw (stacked) observations the actions were taken on, `num_envs × obs_dim`.
    pub observations: &'a [f32],
    /// Raw Gaussian samples, `num_envs × act_dim`.
    pub actions: &'a [f32],
    /// Their log-probabilities, one per env.
    pub log_probs: &'a [f32],
    /// The env's answer.
    pub result: &'a PolicyStep,
}

/// Accumulates `num_steps` steps of `num_envs` copies into a fragment. The sequence number is
/// given out only when a fragment is finished, so a discarded partial fragment leaves no gap.
#[derive(Debug, Clone)]
pub struct FragmentBuilder {
    actor_id: u64,
    num_envs: usize,
    num_steps: usize,
    obs_dim: usize,
    act_dim: usize,
    slots: Vec<u32>,
    next_sequence: u64,
    steps: usize,
    current: Fragment,
}

fn shape(msg: String) -> FragmentError {
    FragmentError::BadShape(msg)
}

impl FragmentBuilder {
    /// A builder for `actor_id`'s fragments of `num_steps` steps of `num_envs` copies. `slots`
    /// is empty, or (reproducible mode) one env slot per column.
    pub fn new(
        actor_id: u64,
        num_envs: usize,
        num_steps: usize,
        obs_dim: usize,
        act_dim: usize,
        slots: Vec<u32>,
    ) -> Result<Self, FragmentError> {
        if num_envs == 0 || num_steps == 0 || obs_dim == 0 || act_dim == 0 {
            return Err(shape(format!(
                "num_envs {num_envs}, num_steps {num_steps}, obs_dim {obs_dim} and act_dim \
                 {act_dim} must all be positive"
            )));
        }
        if !slots.is_empty() && slots.len() != num_envs {
            return Err(shape(format!("{} slots for {num_envs} envs", slots.len())));
        }
        let mut b = Self {
            actor_id,
            num_envs,
            num_steps,
            obs_dim,
            act_dim,
            slots,
            next_sequence: 0,
            steps: 0,
            current: Fragment::default(),
        };
        b.begin(0);
        Ok(b)
    }

    /// The sequence number the next finished fragment will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// Steps recorded in the fragment being built.
    pub fn len(&self) -> usize {
        self.steps
    }

    /// Whether no step has been recorded since [`FragmentBuilder::begin`].
    pub fn is_empty(&self) -> bool {
        self.steps == 0
    }

    /// Whether the fragment has all its steps.
    pub fn is_full(&self) -> bool {
        self.steps == self.num_steps
    }

    /// Starts a fragment acted by `policy_version`, discarding any unfinished one.
    pub fn begin(&mut self, policy_version: u64) {
        let n = self.num_envs * self.num_steps;
        let mut f = std::mem::take(&mut self.current);
        for v in [
            &mut f.observations,
            &mut f.actions,
            &mut f.log_probs,
            &mut f.rewards,
        ] {
            v.clear();
        }
        f.terminated.clear();
        f.truncated.clear();
        f.final_observations.clear();
        f.bootstrap_observations.clear();
        f.episodes.clear();
        f.observations.reserve(n * self.obs_dim);
        f.actions.reserve(n * self.act_dim);
        f.log_probs.reserve(n);
        f.rewards.reserve(n);
        f.terminated.reserve(n);
        f.truncated.reserve(n);
        f.env_frames = 0;
        f.actor_id = self.actor_id;
        f.policy_version = policy_version;
        f.num_envs = self.num_envs;
        f.num_steps = self.num_steps;
        f.slots.clone_from(&self.slots);
        self.current = f;
        self.steps = 0;
    }

    /// Records one step of every copy. A truncated (and not terminated) copy must come with
    /// its true final observation; it becomes a [`FinalObservation`] of this step.
    pub fn push(&mut self, step: StepRecord<'_>) -> Result<(), FragmentError> {
        let (n, r) = (self.num_envs, step.result);
        if self.is_full() {
            return Err(shape(format!(
                "fragment already has its {} steps",
                self.num_steps
            )));
        }
        for (name, got, expected) in [
            ("observations", step.observations.len(), n * self.obs_dim),
            ("actions", step.actions.len(), n * self.act_dim),
            ("log_probs", step.log_probs.len(), n),
            ("rewards", r.rewards.len(), n),
            ("terminated", r.terminated.len(), n),
            ("truncated", r.truncated.len(), n),
            ("final_obs", r.final_obs.len(), n),
        ] {
            if got != expected {
                return Err(shape(format!(
                    "step {name} has {got} values, expected {expected}"
                )));
            }
        }
        let t = self.steps;
        for e in 0..n {
            if r.truncated[e] && !r.terminated[e] {
                let obs = r.final_obs[e].as_ref().ok_or_else(|| {
                    shape(format!(
                        "env {e} was truncated at step {t} without a final observation"
                    ))
                })?;
                self.current.final_observations.push(FinalObservation {
                    step: t,
                    env: e,
                    observation: obs.clone(),
                });
            }
        }
        let f = &mut self.current;
        f.observations.extend_from_slice(step.observations);
        f.actions.extend_from_slice(step.actions);
        f.log_probs.extend_from_slice(step.log_probs);
        f.rewards.extend_from_slice(&r.rewards);
        f.terminated.extend_from_slice(&r.terminated);
        f.truncated.extend_from_slice(&r.truncated);
        f.episodes.extend_from_slice(&r.episodes);
        f.env_frames += r.frames;
        self.steps += 1;
        Ok(())
    }

    /// Completes the full fragment with the observations after its last step (`num_envs ×
    /// obs_dim`), checks it, numbers it and starts an empty one for the same policy version.
    /// An invalid fragment (e.g. a non-finite observation) is an error and uses no number.
    pub fn finish(&mut self, bootstrap_observations: &[f32]) -> Result<Fragment, FragmentError> {
        if !self.is_full() {
            return Err(shape(format!(
                "fragment has {} of its {} steps",
                self.steps, self.num_steps
            )));
        }
        let version = self.current.policy_version;
        let mut f = std::mem::take(&mut self.current);
        f.bootstrap_observations = bootstrap_observations.to_vec();
        f.sequence = self.next_sequence;
        let checked = f.validate(self.obs_dim, self.act_dim, usize::MAX);
        self.begin(version);
        checked?;
        self.next_sequence += 1;
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{ACT_DIM, EpisodeSummary, OBS_DIM, Outcome};

    /// A synthetic step of two envs whose flags are given; every truncated copy gets a
    /// final observation filled with `100 + env`.
    fn step(terminated: [bool; 2], truncated: [bool; 2], _obs_fill: f32) -> PolicyStep {
        let final_obs = (0..2)
            .map(|e| (terminated[e] || truncated[e]).then(|| vec![100.0 + e as f32; OBS_DIM]))
            .collect();
        let episodes = (0..2)
            .filter(|&e| terminated[e] || truncated[e])
            .map(|e| EpisodeSummary {
                env: e,
                seed: 40 + e as u64,
                episode_return: -3.5,
                length: 7,
                outcome: if terminated[e] {
                    Outcome::Fell
                } else {
                    Outcome::TimeLimit
                },
                final_x: 4.5,
            })
            .collect();
        PolicyStep {
            rewards: vec![0.25, -0.5],
            terminated: terminated.to_vec(),
            truncated: truncated.to_vec(),
            final_obs,
            episodes,
            frames: 3,
        }
    }

    fn push(b: &mut FragmentBuilder, s: &PolicyStep, obs_fill: f32) {
        b.push(StepRecord {
            observations: &[obs_fill; 2 * OBS_DIM],
            actions: &[0.3; 2 * ACT_DIM],
            log_probs: &[-1.5, -2.5],
            result: s,
        })
        .expect("well-shaped step");
    }

    #[test]
    fn final_observations_exist_exactly_for_truncations_without_termination() {
        let mut b = FragmentBuilder::new(9, 2, 3, OBS_DIM, ACT_DIM, vec![]).expect("shape");
        b.begin(4);
        // Step 0: env 0 truncated only. Step 1: env 1 terminated and truncated at once (no
        // final observation needed). Step 2: env 0 terminated only, env 1 truncated only.
        let steps = [
            step([false, false], [true, false], 1.0),
            step([false, true], [false, true], 2.0),
            step([true, false], [false, true], 3.0),
        ];
        for (t, s) in steps.iter().enumerate() {
            push(&mut b, s, t as f32);
        }
        let f = b.finish(&[9.0; 2 * OBS_DIM]).expect("valid");
        assert_eq!(f.validate(OBS_DIM, ACT_DIM, 6), Ok(()));
        let at: Vec<(usize, usize)> = f
            .final_observations
            .iter()
            .map(|o| (o.step, o.env))
            .collect();
        assert_eq!(at, [(0, 0), (2, 1)]);
        assert_eq!(f.final_observations[1].observation, vec![101.0; OBS_DIM]);
        assert_eq!((f.actor_id, f.sequence, f.policy_version), (9, 0, 4));
        assert_eq!(f.terminated, [false, false, false, true, true, false]);
        assert_eq!(f.truncated, [true, false, false, true, false, true]);
        assert_eq!(&f.observations[2 * OBS_DIM..2 * OBS_DIM + 1], &[1.0]);
        assert_eq!(f.bootstrap_observations, vec![9.0; 2 * OBS_DIM]);
        assert_eq!(f.episodes.len(), 4);
        assert_eq!(f.episodes[0].seed, 40);
        assert_eq!(f.episodes[3].outcome, Outcome::TimeLimit);
        assert_eq!(
            (f.env_frames, f.frames(), f.steps()),
            (9, 9, 6),
            "3 frames a step"
        );
    }

    #[test]
    fn sequence_numbers_count_finished_fragments_only() {
        let mut b = FragmentBuilder::new(1, 2, 2, OBS_DIM, ACT_DIM, vec![5, 6]).expect("shape");
        let quiet = step([false; 2], [false; 2], 0.0);
        let mut seen = Vec::new();
        for round in 0..4 {
            b.begin(round);
            push(&mut b, &quiet, 0.0);
            if round == 1 {
                // Abandoned half-way (shutdown or a lost stream): no number is used up.
                continue;
            }
            push(&mut b, &quiet, 0.0);
            assert!(b.is_full());
            let f = b.finish(&[0.0; 2 * OBS_DIM]).expect("valid");
            assert_eq!(f.slots, [5, 6]);
            seen.push((f.sequence, f.policy_version));
        }
        assert_eq!(seen, [(0, 0), (1, 2), (2, 3)]);
    }

    #[test]
    fn malformed_steps_and_fragments_are_refused() {
        let mut b = FragmentBuilder::new(1, 2, 1, OBS_DIM, ACT_DIM, vec![]).expect("shape");
        let quiet = step([false; 2], [false; 2], 0.0);
        let err = b
            .push(StepRecord {
                observations: &[0.0; OBS_DIM],
                actions: &[0.0; 2 * ACT_DIM],
                log_probs: &[0.0; 2],
                result: &quiet,
            })
            .expect_err("one env's observations for two envs");
        assert!(
            err.to_string().contains("observations has 24 values"),
            "{err}"
        );
        let mut lost = step([false; 2], [true, false], 0.0);
        lost.final_obs[0] = None;
        let err = b
            .push(StepRecord {
                observations: &[0.0; 2 * OBS_DIM],
                actions: &[0.0; 2 * ACT_DIM],
                log_probs: &[0.0; 2],
                result: &lost,
            })
            .expect_err("truncation without final observation");
        assert!(
            err.to_string().contains("without a final observation"),
            "{err}"
        );
        assert!(b.finish(&[0.0; 2 * OBS_DIM]).is_err(), "not full yet");
        push(&mut b, &quiet, f32::NAN);
        let err = b.finish(&[0.0; 2 * OBS_DIM]).expect_err("NaN observation");
        assert!(matches!(err, FragmentError::NonFinite(_)));
        push(&mut b, &quiet, 0.0);
        assert_eq!(b.finish(&[0.0; 2 * OBS_DIM]).expect("valid").sequence, 0);
        assert!(FragmentBuilder::new(1, 2, 1, OBS_DIM, ACT_DIM, vec![3]).is_err());
    }
}
