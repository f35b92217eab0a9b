//! A serial trainer: steps any vectorised env in-process with the current policy, fills a
//! rollout and calls [`PpoLearner::update`]; plus deterministic evaluation. For tests,
//! debugging and single-machine runs; the distributed service calls the same update.

use stride_common::config::TrainConfig;
use stride_common::policy::{
    ActOutput, ActorCritic, ObsNormalizer, PolicyBundle, PolicyCache, PolicyRng, RewardScaler,
    rng_from_seed,
};

use crate::error::Error;
use crate::ppo::{PpoLearner, Rollout, RolloutStep, UpdateStats};

/// What one vectorised step reports, one entry (or row) per env. Envs that finished an
/// episode have already been reset: `obs` holds their first observation of the next
/// episode and `final_obs` the last one of the finished episode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VecStep {
    /// Observation to act on next, `num_envs × obs_dim`.
    pub obs: Vec<f32>,
    /// Reward for the step.
    pub rewards: Vec<f32>,
    /// The episode reached a terminal state (e.g. the walker fell).
    pub terminated: Vec<bool>,
    /// The episode hit its time limit.
    pub truncated: Vec<bool>,
    /// The true final observation where `terminated || truncated`, `num_envs × obs_dim`
    /// (rows of other envs are unspecified).
    pub final_obs: Vec<f32>,
}

impl VecStep {
    /// Buffers sized for `num_envs` envs with `obs_dim`-wide observations.
    pub fn new(num_envs: usize, obs_dim: usize) -> Self {
        Self {
            obs: vec![0.0; num_envs * obs_dim],
            rewards: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            final_obs: vec![0.0; num_envs * obs_dim],
        }
    }
}

/// The little a trainer needs from a vectorised environment. Actions are the policy's raw
/// Gaussian samples; clipping them to the action bounds is the env's business.
pub trait VecEnvLike {
    /// Number of env copies.
    fn num_envs(&self) -> usize;
    /// Observation width.
    fn obs_dim(&self) -> usize;
    /// Action width.
    fn act_dim(&self) -> usize;
    /// Resets every copy (copy `i` from a seed derived from `seed` and `i`) and writes the
    /// first observations, `num_envs × obs_dim`, into `obs`.
    fn reset_all(&mut self, seed: u64, obs: &mut [f32]);
    /// Steps every copy with its row of `actions` (`num_envs × act_dim`), auto-resetting
    /// finished ones, and fills `out` (sized by [`VecStep::new`]). An env may refuse actions
    /// (e.g. NaN from a diverged policy); the trainer then stops with the error.
    fn step(&mut self, actions: &[f32], out: &mut VecStep) -> Result<(), Error>;
}

/// One finished episode, in raw (unscaled) reward.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeStats {
    /// Sum of raw rewards.
    pub episodic_return: f64,
    /// Steps.
    pub episodic_length: u64,
}

/// The outcome of one collect-and-update iteration.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationReport {
    /// Env steps taken so far, all envs together.
    pub global_step: u64,
    /// The update's statistics.
    pub update: UpdateStats,
    /// Episodes that finished during this rollout.
    pub episodes: Vec<EpisodeStats>,
}

/// Collects rollouts from a [`VecEnvLike`] and trains on them, all on the calling thread.
pub struct SerialTrainer<E: VecEnvLike> {
    env: E,
    cfg: TrainConfig,
    learner: PpoLearner,
    obs_norm: Option<ObsNormalizer>,
    reward_scaler: Option<RewardScaler>,
    rollout: Rollout,
    step: VecStep,
    act: ActOutput,
    cache: PolicyCache,
    /// The observation to act on next, normalised.
    obs: Vec<f32>,
    /// Scratch for normalising final observations.
    final_obs: Vec<f32>,
    final_values: Vec<f32>,
    rewards: Vec<f32>,
    done: Vec<bool>,
    rng: PolicyRng,
    global_step: u64,
    ep_return: Vec<f64>,
    ep_len: Vec<u64>,
}

impl<E: VecEnvLike> SerialTrainer<E> {
    /// A trainer with a fresh policy; validates `cfg` and checks it against the env.
    pub fn new(mut env: E, cfg: TrainConfig) -> Result<Self, Error> {
        cfg.validate()?;
        let (n, od, ad) = (env.num_envs(), env.obs_dim(), env.act_dim());
        if n != cfg.num_envs {
            return Err(Error::EnvMismatch(format!(
                "env has {n} copies, num_envs is {}",
                cfg.num_envs
            )));
        }
        let mut policy = ActorCritic::new(cfg.policy_spec(od, ad), cfg.seed)?;
        policy.fill_log_std(cfg.policy.log_std_init);
        let learner = PpoLearner::new(policy, cfg.ppo.clone(), cfg.seed)?;
        let nc = &cfg.normalize;
        let mut obs_norm = nc
            .obs
            .then(|| ObsNormalizer::new(od, nc.clip_obs, nc.epsilon));
        let reward_scaler = nc
            .reward
            .then(|| RewardScaler::new(n, cfg.ppo.gamma, nc.clip_reward, nc.epsilon));
        let mut raw = vec![0.0; n * od];
        env.reset_all(cfg.seed, &mut raw);
        let mut obs = raw.clone();
        if let Some(norm) = obs_norm.as_mut() {
            norm.update(&raw)?;
            norm.normalize(&raw, &mut obs)?;
        }
        Ok(Self {
            rollout: Rollout::new(n, cfg.num_steps, od, ad),
            step: VecStep::new(n, od),
            act: ActOutput::default(),
            cache: PolicyCache::default(),
            obs,
            final_obs: vec![0.0; od],
            final_values: vec![0.0; n],
            rewards: vec![0.0; n],
            done: vec![false; n],
            rng: rng_from_seed(cfg.seed, 0xAC7),
            global_step: 0,
            ep_return: vec![0.0; n],
            ep_len: vec![0; n],
            env,
            cfg,
            learner,
            obs_norm,
            reward_scaler,
        })
    }

    /// Env steps taken so far, all envs together.
    pub fn global_step(&self) -> u64 {
        self.global_step
    }

    /// Whether `total_timesteps` has been reached.
    pub fn is_done(&self) -> bool {
        self.global_step >= self.cfg.total_timesteps
    }

    /// The current policy.
    pub fn policy(&self) -> &ActorCritic {
        self.learner.policy()
    }

    /// The PPO learner (policy, optimiser state, update count).
    pub fn learner(&self) -> &PpoLearner {
        &self.learner
    }

    /// The environment, e.g. to drain env-specific episode records.
    pub fn env_mut(&mut self) -> &mut E {
        &mut self.env
    }

    /// The current policy with its normalisation statistics, versioned by the update count.
    pub fn bundle(&self) -> PolicyBundle {
        PolicyBundle {
            version: self.learner.num_updates(),
            policy: self.learner.policy().clone(),
            obs_norm: self.obs_norm.clone(),
            return_stats: self.reward_scaler.as_ref().map(|s| s.stats().clone()),
        }
    }

    /// Collects `num_steps` steps from every env and runs one PPO update on them.
    pub fn train_iteration(&mut self) -> Result<IterationReport, Error> {
        let episodes = self.collect()?;
        self.learner
            .policy()
            .forward_critic(&self.obs, &mut self.cache)?;
        let last_values = self.cache.values().to_vec();
        let p = &self.cfg.ppo;
        let batch = self.rollout.finish(&last_values, p.gamma, p.gae_lambda)?;
        let remaining = 1.0 - (self.global_step as f64 / self.cfg.total_timesteps as f64);
        let update = self.learner.update(&batch, remaining.max(0.0) as f32)?;
        Ok(IterationReport {
            global_step: self.global_step,
            update,
            episodes,
        })
    }

    fn collect(&mut self) -> Result<Vec<EpisodeStats>, Error> {
        let n = self.cfg.num_envs;
        let od = self.env.obs_dim();
        let mut episodes = Vec::new();
        self.rollout.clear();
        for _ in 0..self.cfg.num_steps {
            let policy = self.learner.policy();
            policy.act(&self.obs, &mut self.rng, &mut self.cache, &mut self.act)?;
            self.env.step(&self.act.actions, &mut self.step)?;
            let st = &self.step;
            for e in 0..n {
                self.done[e] = st.terminated[e] || st.truncated[e];
                self.ep_return[e] += f64::from(st.rewards[e]);
                self.ep_len[e] += 1;
                if self.done[e] {
                    episodes.push(EpisodeStats {
                        episodic_return: self.ep_return[e],
                        episodic_length: self.ep_len[e],
                    });
                    self.ep_return[e] = 0.0;
                    self.ep_len[e] = 0;
                }
                // Only a time limit needs the final observation's value (see GAE).
                self.final_values[e] = 0.0;
                if st.truncated[e] && !st.terminated[e] {
                    let raw = &st.final_obs[e * od..(e + 1) * od];
                    match &self.obs_norm {
                        Some(norm) => norm.normalize(raw, &mut self.final_obs)?,
                        None => self.final_obs.copy_from_slice(raw),
                    }
                    policy.forward_critic(&self.final_obs, &mut self.cache)?;
                    self.final_values[e] = self.cache.values()[0];
                }
            }
            self.rewards.copy_from_slice(&st.rewards);
            if let Some(scaler) = self.reward_scaler.as_mut() {
                scaler.scale(&mut self.rewards, &self.done)?;
            }
            self.rollout.push(&RolloutStep {
                obs: &self.obs,
                actions: &self.act.actions,
                log_probs: &self.act.log_probs,
                values: &self.act.values,
                rewards: &self.rewards,
                terminated: &st.terminated,
                truncated: &st.truncated,
                final_values: &self.final_values,
            })?;
            match self.obs_norm.as_mut() {
                Some(norm) => {
                    norm.update(&st.obs)?;
                    norm.normalize(&st.obs, &mut self.obs)?;
                }
                None => self.obs.copy_from_slice(&st.obs),
            }
            self.global_step += n as u64;
        }
        Ok(episodes)
    }
}

/// Runs `episodes` episodes with the bundle's mean action and frozen observation
/// normalisation, and returns their raw returns. Episodes are spread evenly over the env
/// copies (as SB3's `evaluate_policy`), so short episodes are not over-represented.
pub fn evaluate<E: VecEnvLike>(
    bundle: &PolicyBundle,
    env: &mut E,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeStats>, Error> {
    let (n, od) = (env.num_envs(), env.obs_dim());
    let spec = bundle.policy.spec();
    if (od, env.act_dim()) != (spec.obs_dim, spec.act_dim) {
        return Err(Error::EnvMismatch(format!(
            "env is {}x{}, the policy {}x{}",
            od,
            env.act_dim(),
            spec.obs_dim,
            spec.act_dim
        )));
    }
    let targets: Vec<usize> = (0..n).map(|i| (episodes + i) / n).collect();
    let mut counts = vec![0usize; n];
    let (mut ret, mut len) = (vec![0.0f64; n], vec![0u64; n]);
    let mut raw = vec![0.0; n * od];
    env.reset_all(seed, &mut raw);
    let mut obs = raw.clone();
    let (mut cache, mut actions, mut step) =
        (PolicyCache::default(), Vec::new(), VecStep::new(n, od));
    let mut out = Vec::with_capacity(episodes);
    while counts.iter().zip(&targets).any(|(c, t)| c < t) {
        if let Some(norm) = &bundle.obs_norm {
            norm.normalize(&raw, &mut obs)?;
        } else {
            obs.copy_from_slice(&raw);
        }
        bundle
            .policy
            .act_deterministic(&obs, &mut cache, &mut actions)?;
        env.step(&actions, &mut step)?;
        for e in 0..n {
            ret[e] += f64::from(step.rewards[e]);
            len[e] += 1;
            if step.terminated[e] || step.truncated[e] {
                if counts[e] < targets[e] {
                    out.push(EpisodeStats {
                        episodic_return: ret[e],
                        episodic_length: len[e],
                    });
                    counts[e] += 1;
                }
                ret[e] = 0.0;
                len[e] = 0;
            }
        }
        raw.copy_from_slice(&step.obs);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;
    use stride_common::config::{NormalizeConfig, PolicyConfig, PpoConfig};

    /// A 1-D point mass that must reach a target: observation `[position, target]`, action a
    /// velocity command clipped to ±1 (moving 0.1 per step), reward `1 − |position − target|`
    /// per step, termination when it leaves `[−1.5, 1.5]` and truncation after 32 steps.
    /// Start and target are uniform in `[−1, 1]`. Driving straight to the target and holding
    /// it scores about 29 per episode; standing still about 10, random actions less.
    struct PointMass {
        pos: Vec<f32>,
        target: Vec<f32>,
        t: Vec<u32>,
        rng: PolicyRng,
    }

    const HORIZON: u32 = 32;

    impl PointMass {
        fn new(n: usize) -> Self {
            Self {
                pos: vec![0.0; n],
                target: vec![0.0; n],
                t: vec![0; n],
                rng: rng_from_seed(0, 0),
            }
        }

        fn reset_one(&mut self, e: usize) {
            self.pos[e] = self.rng.random_range(-1.0..1.0);
            self.target[e] = self.rng.random_range(-1.0..1.0);
            self.t[e] = 0;
        }

        fn write_obs(&self, e: usize, out: &mut [f32]) {
            out[2 * e] = self.pos[e];
            out[2 * e + 1] = self.target[e];
        }
    }

    impl VecEnvLike for PointMass {
        fn num_envs(&self) -> usize {
            self.pos.len()
        }
        fn obs_dim(&self) -> usize {
            2
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn reset_all(&mut self, seed: u64, obs: &mut [f32]) {
            self.rng = rng_from_seed(seed, 0xE4);
            for e in 0..self.pos.len() {
                self.reset_one(e);
                self.write_obs(e, obs);
            }
        }
        fn step(&mut self, actions: &[f32], out: &mut VecStep) -> Result<(), Error> {
            for (e, a) in actions.iter().enumerate().take(self.pos.len()) {
                self.pos[e] += 0.1 * a.clamp(-1.0, 1.0);
                self.t[e] += 1;
                out.rewards[e] = 1.0 - (self.pos[e] - self.target[e]).abs();
                out.terminated[e] = self.pos[e].abs() > 1.5;
                out.truncated[e] = !out.terminated[e] && self.t[e] >= HORIZON;
                if out.terminated[e] || out.truncated[e] {
                    self.write_obs(e, &mut out.final_obs);
                    self.reset_one(e);
                }
                self.write_obs(e, &mut out.obs);
            }
            Ok(())
        }
    }

    fn config(seed: u64) -> TrainConfig {
        TrainConfig {
            // The trainer steps the point-mass env below and never reads the id.
            env_id: stride_common::env::EnvId::BipedalWalker,
            seed,
            total_timesteps: 40 * 8 * 64,
            num_envs: 8,
            num_steps: 64,
            policy: PolicyConfig::default(),
            ppo: PpoConfig {
                gamma: 0.95,
                gae_lambda: 0.9,
                n_epochs: 4,
                minibatch_size: 64,
                learning_rate: 1e-3,
                ..PpoConfig::default()
            },
            normalize: NormalizeConfig {
                obs: true,
                reward: true,
                ..NormalizeConfig::default()
            },
        }
    }

    fn mean_return(eps: &[EpisodeStats]) -> f64 {
        eps.iter().map(|e| e.episodic_return).sum::<f64>() / eps.len() as f64
    }

    /// Mean return of uniformly random actions in [−1, 1].
    fn random_policy_return(episodes: usize) -> f64 {
        let mut env = PointMass::new(4);
        let mut rng = rng_from_seed(77, 0);
        let mut obs = vec![0.0; 8];
        env.reset_all(5, &mut obs);
        let mut step = VecStep::new(4, 2);
        let (mut ret, mut done) = (vec![0.0f64; 4], Vec::new());
        while done.len() < episodes {
            let actions: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
            env.step(&actions, &mut step).expect("valid actions");
            for (e, r) in ret.iter_mut().enumerate() {
                *r += f64::from(step.rewards[e]);
                if step.terminated[e] || step.truncated[e] {
                    done.push(*r);
                    *r = 0.0;
                }
            }
        }
        done.iter().sum::<f64>() / done.len() as f64
    }

    const THRESHOLD: f64 = 24.0;

    /// PPO learns the point-mass task: after 20k steps the deterministic policy's mean return
    /// clears a bar that random actions and the untrained policy cannot reach.
    #[test]
    fn ppo_learns_point_mass() {
        let mut trainer = SerialTrainer::new(PointMass::new(8), config(1)).expect("config");
        let untrained = evaluate(&trainer.bundle(), &mut PointMass::new(4), 40, 9).expect("eval");
        let mut last = None;
        while !trainer.is_done() {
            let r = trainer.train_iteration().expect("iteration");
            assert!(r.update.policy_loss.is_finite() && r.update.value_loss.is_finite());
            last = Some(r);
        }
        let bundle = trainer.bundle();
        let trained = evaluate(&bundle, &mut PointMass::new(4), 40, 9).expect("eval");
        let (before, after, random) = (
            mean_return(&untrained),
            mean_return(&trained),
            random_policy_return(40),
        );
        let last = last.expect("at least one iteration");
        assert_eq!(trained.len(), 40);
        assert!(random < THRESHOLD - 5.0, "random actions score {random}");
        assert!(before < THRESHOLD - 5.0, "untrained policy scores {before}");
        assert!(
            after > THRESHOLD,
            "trained policy scores {after} (untrained {before}, random {random}); last update {last:?}"
        );
        assert!(
            last.update.explained_variance > 0.5,
            "critic learned: {:?}",
            last.update
        );
        // The bundle carries the normalisation the policy was trained with.
        let back = PolicyBundle::from_bytes(&bundle.to_bytes()).expect("round trip");
        let again = evaluate(&back, &mut PointMass::new(4), 40, 9).expect("eval");
        assert_eq!(mean_return(&again), after);
    }

    #[test]
    fn same_seed_same_training() {
        let run = |seed| {
            let mut cfg = config(seed);
            cfg.total_timesteps = 2 * 8 * 64;
            let mut t = SerialTrainer::new(PointMass::new(8), cfg).expect("config");
            let reports: Vec<_> = (0..2)
                .map(|_| t.train_iteration().expect("iteration"))
                .collect();
            (t.policy().params().to_vec(), reports)
        };
        let (a, ra) = run(3);
        let (b, rb) = run(3);
        let (c, _) = run(4);
        assert_eq!(a, b);
        assert_eq!(ra, rb);
        assert_ne!(a, c);
    }

    #[test]
    fn rejects_env_that_does_not_match_the_config() {
        assert!(SerialTrainer::new(PointMass::new(3), config(0)).is_err());
        let mut bad = config(0);
        bad.ppo.minibatch_size = 10_000;
        assert!(SerialTrainer::new(PointMass::new(8), bad).is_err());
    }
}
