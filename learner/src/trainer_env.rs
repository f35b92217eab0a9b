//! [`TrainerVecEnv`]: a registered env's [`VecEnv`] behind the trainer's [`VecEnvLike`], so the
//! serial trainer and [`evaluate`](crate::trainer::evaluate) run on the real env.
//!
//! A thin wrapper rather than an `impl` on [`VecEnv`] itself: the trainer only sees generic
//! episode statistics, so the wrapper keeps the env's own [`EpisodeRecord`]s (with how each
//! episode ended) until the caller drains them with [`TrainerVecEnv::take_episodes`].

use stride_common::env::{EnvConfig, EpisodeRecord, VecEnv};

use crate::error::Error;
use crate::trainer::{VecEnvLike, VecStep};

/// `num_envs` copies of one env with auto-reset, as a [`VecEnvLike`].
pub struct TrainerVecEnv {
    config: EnvConfig,
    inner: VecEnv,
    episodes: Vec<EpisodeRecord>,
}

impl TrainerVecEnv {
    /// `num_envs` copies of the env described by `config`. Each copy is reset again by
    /// [`VecEnvLike::reset_all`], which picks the seeds.
    pub fn new(config: EnvConfig, num_envs: usize) -> Self {
        Self {
            config,
            inner: VecEnv::new(config, num_envs, 0),
            episodes: Vec::new(),
        }
    }

    /// The env every copy runs.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The wrapped env, e.g. to render one of its copies.
    pub fn inner(&self) -> &VecEnv {
        &self.inner
    }

    /// Episodes finished since the last call (or the last reset), in the order they ended.
    pub fn take_episodes(&mut self) -> Vec<EpisodeRecord> {
        std::mem::take(&mut self.episodes)
    }
}

impl VecEnvLike for TrainerVecEnv {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }

    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }

    /// Rebuilds the copies with base seed `seed`: episode `j` of copy `k` uses seed
    /// `seed + j·num_envs + k` (see [`VecEnv`]). Drops undrained episode records.
    fn reset_all(&mut self, seed: u64, obs: &mut [f32]) {
        self.inner = VecEnv::new(self.config, self.inner.num_envs(), seed);
        self.episodes.clear();
        obs.copy_from_slice(self.inner.observations());
    }

    fn step(&mut self, actions: &[f32], out: &mut VecStep) -> Result<(), Error> {
        let step = self.inner.step(actions)?;
        out.obs.copy_from_slice(&step.obs);
        out.rewards.copy_from_slice(&step.rewards);
        out.terminated.copy_from_slice(&step.terminated);
        out.truncated.copy_from_slice(&step.truncated);
        let d = self.inner.obs_dim();
        for (k, final_obs) in step.final_obs.iter().enumerate() {
            if let Some(o) = final_obs {
                out.final_obs[k * d..(k + 1) * d].copy_from_slice(o);
            }
        }
        self.episodes.extend(step.episodes);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::config::{NormalizeConfig, PpoConfig, TrainConfig};
    use stride_common::env::constants::{ACT_DIM, OBS_DIM};
    use stride_common::env::{EnvError, EnvId, Outcome};

    use crate::trainer::{EpisodeStats, IterationReport, SerialTrainer, evaluate};

    /// A 50-step time limit, so that a 128-step rollout is sure to finish episodes (by
    /// truncation if the walker does not fall first) and the time-limit bootstrap runs.
    fn short_walker() -> EnvConfig {
        EnvConfig {
            id: EnvId::BipedalWalker,
            max_episode_steps: Some(50),
        }
    }

    fn config(seed: u64) -> TrainConfig {
        TrainConfig {
            seed,
            total_timesteps: 2 * 2 * 64,
            num_envs: 2,
            num_steps: 64,
            ppo: PpoConfig {
                gamma: 0.999,
                n_epochs: 2,
                minibatch_size: 64,
                ..PpoConfig::default()
            },
            normalize: NormalizeConfig {
                obs: true,
                reward: true,
                ..NormalizeConfig::default()
            },
            ..TrainConfig::default()
        }
    }

    type Run = (Vec<f32>, Vec<IterationReport>, Vec<EpisodeRecord>);

    fn run(seed: u64) -> Run {
        let env = TrainerVecEnv::new(short_walker(), 2);
        let mut trainer = SerialTrainer::new(env, config(seed)).expect("valid config");
        let mut reports = Vec::new();
        let mut records = Vec::new();
        while !trainer.is_done() {
            reports.push(trainer.train_iteration().expect("iteration"));
            records.extend(trainer.env_mut().take_episodes());
        }
        (trainer.policy().params().to_vec(), reports, records)
    }

    #[test]
    fn serial_trainer_runs_on_the_walker_and_is_deterministic() {
        let (params, reports, records) = run(5);
        assert_eq!(reports.len(), 2);
        assert_eq!(reports[1].global_step, 256);
        assert!(
            reports
                .iter()
                .all(|r| r.update.policy_loss.is_finite() && r.update.value_loss.is_finite())
        );
        // 128 steps per copy under a 50-step limit: at least two episodes each.
        assert!(records.len() >= 4, "{records:?}");
        assert!(records.iter().all(|r| r.length <= 50));
        assert!(
            records
                .iter()
                .all(|r| (r.outcome == Outcome::TimeLimit) == (r.length == 50)
                    || r.outcome == Outcome::Fell),
            "{records:?}"
        );
        // The trainer's own tally and the env's records describe the same episodes.
        let tallied: Vec<EpisodeStats> = reports.iter().flat_map(|r| r.episodes.clone()).collect();
        let recorded: Vec<EpisodeStats> = records
            .iter()
            .map(|r| EpisodeStats {
                episodic_return: r.episode_return,
                episodic_length: u64::from(r.length),
            })
            .collect();
        assert_eq!(tallied, recorded);

        let again = run(5);
        assert_eq!(params, again.0, "same seed, bit-identical weights");
        assert_eq!((reports, records), (again.1, again.2));
        assert_ne!(params, run(6).0);
    }

    #[test]
    fn evaluation_runs_the_requested_episodes() {
        let trainer =
            SerialTrainer::new(TrainerVecEnv::new(short_walker(), 2), config(1)).expect("config");
        let bundle = trainer.bundle();
        let mut env = TrainerVecEnv::new(short_walker(), 3);
        let eps = evaluate(&bundle, &mut env, 5, 1000).expect("eval");
        assert_eq!(eps.len(), 5);
        assert!(eps.iter().all(|e| e.episodic_length <= 50));
        let again = evaluate(&bundle, &mut env, 5, 1000).expect("eval");
        assert_eq!(eps, again, "evaluation is a function of the seed");
    }

    #[test]
    fn reset_all_seeds_the_copies_and_non_finite_actions_are_refused() {
        let mut env = TrainerVecEnv::new(short_walker(), 2);
        let mut a = vec![0.0; 2 * OBS_DIM];
        let mut b = vec![0.0; 2 * OBS_DIM];
        env.reset_all(3, &mut a);
        let reference = VecEnv::new(short_walker(), 2, 3);
        assert_eq!(a, reference.observations());
        env.reset_all(4, &mut b);
        assert_ne!(a, b);

        // Stepped alike, the wrapper reports what the raw env reports, final rows included.
        let mut raw = VecEnv::new(short_walker(), 2, 4);
        let mut out = VecStep::new(2, OBS_DIM);
        let mut actions = vec![0.0; 2 * ACT_DIM];
        let mut ended = 0;
        for _ in 0..60 {
            env.step(&actions, &mut out).expect("valid");
            let want = raw.step(&actions).expect("valid");
            assert_eq!(
                (&out.obs, &out.rewards, &out.terminated, &out.truncated),
                (&want.obs, &want.rewards, &want.terminated, &want.truncated)
            );
            for (k, f) in want.final_obs.iter().enumerate() {
                if let Some(f) = f {
                    assert_eq!(&out.final_obs[k * OBS_DIM..(k + 1) * OBS_DIM], &f[..]);
                    ended += 1;
                }
            }
        }
        assert!(ended >= 2, "both copies hit the 50-step limit");
        assert_eq!(env.take_episodes().len(), ended);
        actions[5] = f32::NAN;
        assert!(matches!(
            env.step(&actions, &mut out),
            Err(Error::Env(EnvError::NonFiniteAction { index: 5, .. }))
        ));
    }
}
