//! Turning fragments into PPO batches: [`BatchAssembler`] normalises observations, scales
//! rewards, runs GAE per fragment, calls [`PpoLearner::update`] when a batch is full and
//! versions the result. Plain structs, no threads or clocks: the service's update thread
//! (`service/worker.rs`) and the serial trainer (`trainer.rs`) drive them.

use std::collections::{BTreeMap, HashMap};

use stride_common::config::{TrainConfig, TrainEnvConfig};
use stride_common::env::{Outcome, Variation};
use stride_common::policy::{
    ActorCritic, ObsNormalizer, PolicyBundle, PolicyCache, RunningMeanStd, gaussian,
};
use stride_common::rollout::Fragment;

use super::gae::RHO_BAR;
use super::{Batch, GaeInputs, OptimizerState, PpoLearner, UpdateStats, compute_gae};
use crate::error::Error;
use crate::training_state::{AssemblerState, InitFrom};

/// Reward scaling as SB3's `VecNormalize` does it (each reward divided by the standard
/// deviation of the discounted return, then clipped), with one discounted-return stream per
/// (actor, env column) and one set of return statistics shared by all streams, so every
/// actor's rewards are scaled alike.
#[derive(Clone, Debug)]
pub struct ReturnScaler {
    rms: RunningMeanStd,
    streams: HashMap<u64, Vec<f64>>,
    gamma: f64,
    clip: f32,
    epsilon: f32,
}

impl ReturnScaler {
    /// A scaler with empty statistics.
    pub fn new(gamma: f32, clip: f32, epsilon: f32) -> Self {
        Self {
            rms: RunningMeanStd::new(1),
            streams: HashMap::new(),
            gamma: f64::from(gamma),
            clip,
            epsilon,
        }
    }

    /// The statistics of the discounted return.
    pub fn stats(&self) -> &RunningMeanStd {
        &self.rms
    }

    /// Scales one step of `actor`'s env columns in place: each column's return becomes
    /// `γR + r`, the statistics take in the row, rewards are divided by `√(var + ε)` and
    /// clipped, and `done[i]` restarts column `i`'s return. An actor whose column count
    /// changes starts its streams over.
    pub fn scale_row(
        &mut self,
        actor: u64,
        rewards: &mut [f32],
        done: &[bool],
    ) -> Result<(), Error> {
        if rewards.len() != done.len() {
            return Err(Error::BadBatch(format!(
                "{} rewards but {} done flags",
                rewards.len(),
                done.len()
            )));
        }
        let returns = self.streams.entry(actor).or_default();
        if returns.len() != rewards.len() {
            *returns = vec![0.0; rewards.len()];
        }
        let mut row = Vec::with_capacity(rewards.len());
        for (ret, &r) in returns.iter_mut().zip(rewards.iter()) {
            *ret = *ret * self.gamma + f64::from(r);
            row.push(*ret as f32);
        }
        self.rms.update(&row)?;
        let inv = (1.0 / (self.rms.var()[0] + f64::from(self.epsilon)).sqrt()) as f32;
        for ((r, ret), &d) in rewards.iter_mut().zip(returns.iter_mut()).zip(done) {
            *r = (*r * inv).clamp(-self.clip, self.clip);
            if d {
                *ret = 0.0;
            }
        }
        Ok(())
    }

    /// Each (actor, column) stream's discounted return so far, by actor.
    pub fn streams(&self) -> BTreeMap<u64, Vec<f64>> {
        self.streams.iter().map(|(&k, v)| (k, v.clone())).collect()
    }

    /// Continues from saved statistics and streams.
    pub fn restore(&mut self, rms: RunningMeanStd, streams: BTreeMap<u64, Vec<f64>>) {
        self.rms = rms;
        self.streams = streams.into_iter().collect();
    }

    /// Forgets an actor's return streams (it left).
    pub fn forget(&mut self, actor: u64) {
        self.streams.remove(&actor);
    }
}

/// What became of a fragment handed to [`BatchAssembler::add`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// Its steps joined the batch.
    Accepted {
        /// Samples (policy decisions) added.
        steps: u64,
        /// Env frames they took ([`Fragment::frames`]): what the step budget counts.
        frames: u64,
        /// Learner version minus the fragment's.
        lag: u64,
    },
    /// Its policy was more than `max_policy_lag` versions old; nothing was used.
    Stale {
        /// Learner version minus the fragment's.
        lag: u64,
    },
    /// Its policy was recent enough but had drifted past the KL bound from the current one,
    /// or so far that the KL estimate is not finite (with or without a bound); nothing was
    /// used.
    Diverged {
        /// Learner version minus the fragment's.
        lag: u64,
        /// The estimated KL(μ ‖ π_prox) over the fragment's steps.
        kl: f32,
    },
}

/// The learner's training state between fragments: policy and optimiser, observation
/// statistics (running, and as published with the current version), reward scaling, the
/// batch being filled, and the step budget.
pub struct BatchAssembler {
    learner: PpoLearner,
    gamma: f32,
    gae_lambda: f32,
    batch_size: usize,
    total_timesteps: u64,
    max_lag: u64,
    max_kl: Option<f32>,
    /// The reward falls are trained with instead of the env's (`train_env.fall_penalty`).
    fall_penalty: Option<f32>,
    /// How actors' envs start episodes (`train_env`'s curriculum and randomisation).
    train_env: TrainEnvConfig,
    obs_norm: Option<ObsNormalizer>,
    /// The observation statistics published with the current version: what its actors
    /// normalise with, and so what the current policy sees an observation as. Every accepted
    /// fragment is stored normalised with them, whichever version acted it: the proximal
    /// policy's log-probs and the critic's values must be those of the current policy and
    /// critic on the observation as they would see it, and the update trains the policy on
    /// the inputs it acts on next. For a fragment of the current version they are the
    /// statistics its actor used (as SB3 stores the observations it acted on).
    published_norm: Option<ObsNormalizer>,
    rewards: Option<ReturnScaler>,
    batch: Batch,
    version: u64,
    env_steps: u64,
    /// Samples of the batch acted by an older policy, and their KL sum.
    stale: (u64, f64),
    cache: PolicyCache,
}

impl BatchAssembler {
    /// A fresh policy for an env of the given widths, initialised as the serial trainer does.
    pub fn new(
        cfg: &TrainConfig,
        obs_dim: usize,
        act_dim: usize,
        max_lag: u64,
    ) -> Result<Self, Error> {
        cfg.validate()?;
        let spec = cfg.policy_spec(obs_dim, act_dim);
        // The network's input: `policy.obs_stack` stacked observations, which observation
        // normalisation and the batch hold whole.
        let input_dim = spec.obs_dim;
        let mut policy = ActorCritic::new(spec, cfg.seed)?;
        policy.fill_log_std(cfg.policy.log_std_init);
        let learner = PpoLearner::new(policy, cfg.ppo.clone(), cfg.seed)?;
        let nc = &cfg.normalize;
        let obs_norm = nc
            .obs
            .then(|| ObsNormalizer::new(input_dim, nc.clip_obs, nc.epsilon));
        let rewards = nc
            .reward
            .then(|| ReturnScaler::new(cfg.ppo.gamma, nc.clip_reward, nc.epsilon));
        Ok(Self {
            learner,
            gamma: cfg.ppo.gamma,
            gae_lambda: cfg.ppo.gae_lambda,
            batch_size: cfg.batch_size(),
            total_timesteps: cfg.total_timesteps,
            max_lag,
            max_kl: None,
            fall_penalty: cfg.train_env.fall_penalty,
            train_env: cfg.train_env.clone(),
            published_norm: obs_norm.clone(),
            obs_norm,
            rewards,
            batch: Batch::new(input_dim, act_dim),
            version: 0,
            env_steps: 0,
            stale: (0, 0.0),
            cache: PolicyCache::default(),
        })
    }

    /// An assembler that continues from a checkpoint's state. The state must fit `cfg`: the
    /// same network shape and the same normalisation switches.
    pub fn resume(
        cfg: &TrainConfig,
        obs_dim: usize,
        act_dim: usize,
        max_lag: u64,
        state: AssemblerState,
    ) -> Result<Self, Error> {
        let mut asm = Self::new(cfg, obs_dim, act_dim, max_lag)?;
        let AssemblerState {
            bundle,
            optimizer,
            env_steps,
            return_streams,
        } = state;
        asm.check_fits(&bundle)?;
        asm.learner = PpoLearner::restore(bundle.policy, cfg.ppo.clone(), optimizer)?;
        if let (Some(norm), Some(saved)) = (asm.obs_norm.as_mut(), bundle.obs_norm) {
            *norm = ObsNormalizer::from_stats(saved.stats().clone(), norm.clip(), norm.epsilon());
        }
        if let (Some(r), Some(stats)) = (asm.rewards.as_mut(), bundle.return_stats) {
            r.restore(stats, return_streams);
        }
        asm.version = bundle.version;
        asm.env_steps = env_steps;
        asm.published_norm = asm.obs_norm.clone();
        Ok(asm)
    }

    /// A fresh assembler for `cfg` whose policy, normalisation statistics and (if `init`
    /// keeps them) optimiser moments are taken over from a trained policy; version, steps and
    /// everything else start as in [`new`](Self::new). The policy must have the shape `cfg`
    /// asks for and the same normalisation switches.
    pub fn init_from(
        cfg: &TrainConfig,
        obs_dim: usize,
        act_dim: usize,
        max_lag: u64,
        init: InitFrom,
    ) -> Result<Self, Error> {
        let mut asm = Self::new(cfg, obs_dim, act_dim, max_lag)?;
        let InitFrom { bundle, optimizer } = init;
        asm.check_fits(&bundle)?;
        asm.learner = match optimizer {
            None => PpoLearner::new(bundle.policy, cfg.ppo.clone(), cfg.seed)?,
            Some(saved) => {
                // The moments carry over; the shuffling generator and the update count are
                // this run's.
                let fresh = asm.learner.optimizer_state();
                let state = OptimizerState {
                    adam_steps: saved.adam_steps,
                    adam_m: saved.adam_m,
                    adam_v: saved.adam_v,
                    ..fresh
                };
                PpoLearner::restore(bundle.policy, cfg.ppo.clone(), state)?
            }
        };
        if let (Some(norm), Some(saved)) = (asm.obs_norm.as_mut(), bundle.obs_norm) {
            *norm = ObsNormalizer::from_stats(saved.stats().clone(), norm.clip(), norm.epsilon());
        }
        if let (Some(r), Some(stats)) = (asm.rewards.as_mut(), bundle.return_stats) {
            r.restore(stats, BTreeMap::new());
        }
        asm.published_norm = asm.obs_norm.clone();
        Ok(asm)
    }

    /// Refuses a saved policy that does not fit this assembler's config.
    fn check_fits(&self, bundle: &PolicyBundle) -> Result<(), Error> {
        if bundle.policy.spec() != self.learner.policy().spec() {
            return Err(Error::StateMismatch(format!(
                "the saved policy is {:?}, the config asks for {:?}",
                bundle.policy.spec(),
                self.learner.policy().spec()
            )));
        }
        if bundle.obs_norm.is_some() != self.obs_norm.is_some()
            || bundle.return_stats.is_some() != self.rewards.is_some()
        {
            return Err(Error::StateMismatch(
                "observation or reward normalisation is switched differently from the config"
                    .into(),
            ));
        }
        Ok(())
    }

    /// The state a checkpoint keeps. Meant for the moment after an update, when the batch is
    /// empty; samples of a batch being filled are not part of it.
    pub fn state(&self) -> AssemblerState {
        AssemblerState {
            bundle: self.bundle(),
            optimizer: self.learner.optimizer_state(),
            env_steps: self.env_steps,
            return_streams: self
                .rewards
                .as_ref()
                .map(ReturnScaler::streams)
                .unwrap_or_default(),
        }
    }

    /// Drops fragments acted by an older policy whose estimated KL(μ ‖ π_prox) from the
    /// current policy exceeds `max_kl` ([`Verdict::Diverged`]); `None` bounds only the lag.
    pub fn set_max_behaviour_kl(&mut self, max_kl: Option<f32>) {
        self.max_kl = max_kl;
    }

    /// Runs the PPO updates on `threads` threads ([`PpoLearner::set_threads`]).
    pub fn set_learner_threads(&mut self, threads: usize) {
        self.learner.set_threads(threads);
    }

    /// The current policy version (updates done).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Env steps accepted into training.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// How actors' envs start episodes while they act the current version
    /// ([`TrainEnvConfig::variation_at`] the env steps so far).
    pub fn variation(&self) -> Variation {
        self.train_env
            .variation_at(self.env_steps, self.total_timesteps)
    }

    /// Samples in the batch being filled.
    pub fn pending(&self) -> usize {
        self.batch.len()
    }

    /// Whether the step budget is used up.
    pub fn finished(&self) -> bool {
        self.env_steps >= self.total_timesteps
    }

    /// Whether [`update`](Self::update) should run: the batch is full, or the budget is used
    /// up and a partial batch remains.
    pub fn ready(&self) -> bool {
        self.batch.len() >= self.batch_size || (self.finished() && !self.batch.is_empty())
    }

    /// The current policy with the normalisation statistics actors must use with it.
    pub fn bundle(&self) -> PolicyBundle {
        PolicyBundle {
            version: self.version,
            policy: self.learner.policy().clone(),
            obs_norm: self.obs_norm.clone(),
            return_stats: self.rewards.as_ref().map(|r| r.stats().clone()),
        }
    }

    /// Forgets an actor's reward-scaling streams.
    pub fn forget_actor(&mut self, actor: u64) {
        if let Some(r) = self.rewards.as_mut() {
            r.forget(actor);
        }
    }

    /// Adds a validated fragment (shapes checked by [`Fragment::validate`], version not in the
    /// future) to the batch: observations normalised with the statistics published with the
    /// current version, whichever version acted (the current policy and critic judge it),
    /// which then take in its raw observations; rewards scaled per env column; values from the
    /// current critic; GAE within the fragment, bootstrapping from the bootstrap observation
    /// where an episode runs on, from the final observation at a time limit, and from nothing
    /// at a termination. A fragment acted by an older version (up to `max_policy_lag`) gets
    /// the current policy's log-probs as the proximal ones, V-trace targets and advantages
    /// and truncated importance weights ([`compute_gae`], [`Batch::weights`]), unless its
    /// KL bound says it has drifted too far; one of the current version is plain PPO's.
    pub fn add(&mut self, f: &Fragment) -> Result<Verdict, Error> {
        let Some(lag) = self.version.checked_sub(f.policy_version) else {
            return Err(Error::BadBatch(format!(
                "fragment version {} is ahead of the learner's {}",
                f.policy_version, self.version
            )));
        };
        if lag > self.max_lag {
            return Ok(Verdict::Stale { lag });
        }
        let published = &self.published_norm;
        let (n, ne) = (f.steps(), f.num_envs);
        let od = self.batch.obs_dim;
        let normalise = |raw: &[f32]| -> Result<Vec<f32>, Error> {
            let mut out = raw.to_vec();
            if let Some(norm) = published {
                norm.normalize(raw, &mut out)?;
            }
            Ok(out)
        };
        let obs = normalise(&f.observations)?;
        if obs.len() != n * od
            || f.actions.len() != n * self.batch.act_dim
            || f.log_probs.len() != n
        {
            return Err(Error::BadBatch(format!(
                "fragment of {n} steps has {} observation values, {} action values and {} log-probs",
                obs.len(),
                f.actions.len(),
                f.log_probs.len()
            )));
        }
        let bootstrap = normalise(&f.bootstrap_observations)?;
        let mut final_values = vec![0.0; n];
        let policy = self.learner.policy();
        for fo in &f.final_observations {
            policy.forward_critic(&normalise(&fo.observation)?, &mut self.cache)?;
            final_values[fo.step * ne + fo.env] = self.cache.values()[0];
        }
        policy.forward_critic(&bootstrap, &mut self.cache)?;
        let last_values = self.cache.values().to_vec();
        policy.forward_critic(&obs, &mut self.cache)?;
        let values = self.cache.values().to_vec();
        // The proximal policy is the current one, which the update that trains on this batch
        // starts from. A fragment acted by it keeps its own log-probs (the same function, so
        // the ratio is 1 and this is plain PPO); an older one's are recomputed.
        let (log_probs, ratios) = if lag == 0 {
            (f.log_probs.clone(), None)
        } else {
            policy.forward_actor(&obs, &mut self.cache)?;
            let mut prox = vec![0.0; n];
            gaussian::log_probs(self.cache.means(), policy.log_std(), &f.actions, &mut prox);
            let ratios: Vec<f32> = prox
                .iter()
                .zip(&f.log_probs)
                .map(|(p, mu)| (p - mu).exp())
                .collect();
            // (r − 1) − log r with r = π_prox/μ: unbiased for KL(μ ‖ π_prox) under μ's actions.
            let kl = (ratios
                .iter()
                .map(|&r| f64::from(r - 1.0) - f64::from(r).ln())
                .sum::<f64>()
                / n.max(1) as f64) as f32;
            // A ratio that overflowed or underflowed (behaviour log-probs that no policy near
            // the current one gives those actions) makes the estimate infinite or NaN: past
            // any bound, and dropped before anything takes the fragment in.
            if !kl.is_finite() || self.max_kl.is_some_and(|max| kl > max) {
                return Ok(Verdict::Diverged { lag, kl });
            }
            self.stale.0 += n as u64;
            self.stale.1 += f64::from(kl) * n as f64;
            (prox, Some(ratios))
        };

        if let Some(norm) = self.obs_norm.as_mut() {
            norm.update(&f.observations)?;
        }
        let mut rewards = f.rewards.clone();
        if let Some(penalty) = self.fall_penalty {
            for i in f.ends_with(Outcome::Fell) {
                if f.terminated[i] {
                    rewards[i] = penalty;
                }
            }
        }
        if let Some(scaler) = self.rewards.as_mut() {
            let mut done = vec![false; ne];
            for t in 0..f.num_steps {
                let row = t * ne..(t + 1) * ne;
                for (d, (&term, &trunc)) in done.iter_mut().zip(
                    f.terminated[row.clone()]
                        .iter()
                        .zip(&f.truncated[row.clone()]),
                ) {
                    *d = term || trunc;
                }
                scaler.scale_row(f.actor_id, &mut rewards[row], &done)?;
            }
        }
        let (mut advantages, mut returns) = (vec![0.0; n], vec![0.0; n]);
        let inp = GaeInputs {
            num_envs: ne,
            rewards: &rewards,
            values: &values,
            terminated: &f.terminated,
            truncated: &f.truncated,
            final_values: &final_values,
            last_values: &last_values,
            ratios: ratios.as_deref(),
        };
        compute_gae(
            &inp,
            self.gamma,
            self.gae_lambda,
            &mut advantages,
            &mut returns,
        )?;
        let b = &mut self.batch;
        b.obs.extend_from_slice(&obs);
        b.actions.extend_from_slice(&f.actions);
        b.log_probs.extend_from_slice(&log_probs);
        match &ratios {
            None => b.weights.extend(std::iter::repeat_n(1.0, n)),
            Some(r) => b.weights.extend(r.iter().map(|&r| r.min(RHO_BAR))),
        }
        b.values.extend_from_slice(&values);
        b.advantages.extend_from_slice(&advantages);
        b.returns.extend_from_slice(&returns);
        self.env_steps += f.frames();
        Ok(Verdict::Accepted {
            steps: n as u64,
            frames: f.frames(),
            lag,
        })
    }

    /// Runs one PPO update on the batch, empties it and moves to the next version, whose
    /// observation statistics are the ones gathered so far.
    pub fn update(&mut self) -> Result<UpdateStats, Error> {
        let remaining = 1.0 - self.env_steps as f64 / self.total_timesteps as f64;
        let mut stats = self
            .learner
            .update(&self.batch, remaining.max(0.0) as f32)?;
        let (stale, kl_sum) = std::mem::take(&mut self.stale);
        stats.stale_share = (stale as f64 / self.batch.len().max(1) as f64) as f32;
        stats.behaviour_kl = if stale > 0 {
            (kl_sum / stale as f64) as f32
        } else {
            0.0
        };
        let (od, ad) = (self.batch.obs_dim, self.batch.act_dim);
        self.batch = Batch::new(od, ad);
        self.version += 1;
        self.published_norm = self.obs_norm.clone();
        Ok(stats)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use stride_common::config::{NormalizeConfig, PolicyConfig, PpoConfig};
    use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
    use stride_common::rollout::FinalObservation;

    pub(crate) const OD: usize = 3;
    pub(crate) const AD: usize = 2;

    /// A tiny config (2 envs x 8 steps per batch, one epoch) with observation and reward
    /// normalisation on.
    pub(crate) fn config() -> TrainConfig {
        TrainConfig {
            env_id: stride_common::env::EnvId::BipedalWalker,
            seed: 5,
            total_timesteps: 1000,
            num_envs: 2,
            num_steps: 8,
            policy: PolicyConfig {
                obs_stack: 1,
                action_repeat: 1,
                hidden_sizes: vec![8],
                log_std_init: 0.0,
            },
            ppo: PpoConfig {
                n_epochs: 1,
                minibatch_size: 8,
                ..PpoConfig::default()
            },
            normalize: NormalizeConfig {
                obs: true,
                reward: true,
                ..NormalizeConfig::default()
            },
            train_env: Default::default(),
        }
    }

    /// A fragment of `envs × steps` random values; env 0 falls at step 1, env 1 hits the time
    /// limit at the last step.
    pub(crate) fn fragment(
        actor: u64,
        version: u64,
        envs: usize,
        steps: usize,
        seed: u64,
    ) -> Fragment {
        let n = envs * steps;
        let mut rng = rng_from_seed(seed, 1);
        let mut draw = |len: usize, offset: f32| {
            let mut v = vec![0.0; len];
            fill_standard_normal(&mut rng, &mut v);
            v.iter_mut().for_each(|x| *x = 2.0 * *x + offset);
            v
        };
        let mut terminated = vec![false; n];
        let mut truncated = vec![false; n];
        terminated[envs] = true;
        truncated[(steps - 1) * envs + 1] = true;
        Fragment {
            env_frames: 0,
            actor_id: actor,
            sequence: 0,
            policy_version: version,
            num_envs: envs,
            num_steps: steps,
            observations: draw(n * OD, 3.0),
            actions: draw(n * AD, 0.0),
            log_probs: vec![-2.0; n],
            rewards: draw(n, 1.0),
            terminated,
            truncated,
            final_observations: vec![FinalObservation {
                step: steps - 1,
                env: 1,
                observation: draw(OD, 3.0),
            }],
            bootstrap_observations: draw(envs * OD, 3.0),
            episodes: vec![],
            slots: vec![],
        }
    }

    #[test]
    fn rewards_are_divided_by_the_spread_of_the_discounted_return_and_clipped() {
        let mut s = ReturnScaler::new(0.5, 10.0, 0.0);
        let mut r = [1.0f32, 2.0];
        s.scale_row(4, &mut r, &[false, true]).expect("shapes");
        // Returns after step 1: [1, 2]; population variance 0.25, so rewards are divided
        // by 0.5.
        assert!(
            (r[0] - 2.0).abs() < 1e-6 && (r[1] - 4.0).abs() < 1e-6,
            "{r:?}"
        );
        let mut r = [1.0f32, 2.0];
        s.scale_row(4, &mut r, &[false, false]).expect("shapes");
        // Column 0's return is 0.5 · 1 + 1 = 1.5; column 1 restarted, so its return is 2.
        // The returns so far, 1, 2, 1.5, 2, have mean 1.625 and population variance
        // 0.171875.
        let inv = (1.0 / 0.171_875f64.sqrt()) as f32;
        assert!(
            (r[0] - inv).abs() < 1e-5 && (r[1] - 2.0 * inv).abs() < 1e-5,
            "{r:?}"
        );
        assert_eq!(s.stats().count(), 4.0);
        assert!((s.stats().mean()[0] - 1.625).abs() < 1e-12);
        // Returns 1 and -2 have standard deviation 1.5: the rewards scale to 2/3 and -4/3,
        // beyond a clip of 0.5.
        let mut tight = ReturnScaler::new(0.5, 0.5, 0.0);
        let mut r = [1.0f32, -2.0];
        tight.scale_row(1, &mut r, &[false, false]).expect("shapes");
        assert_eq!(r, [0.5, -0.5]);
    }

    #[test]
    fn streams_of_different_actors_keep_their_own_returns() {
        let mut s = ReturnScaler::new(1.0, 100.0, 0.0);
        let (mut a, mut b) = ([1.0f32], [1.0f32]);
        s.scale_row(1, &mut a, &[false]).expect("shapes");
        s.scale_row(2, &mut b, &[false]).expect("shapes");
        // Both streams have return 1 after one step; a shared stream would have reached 2.
        assert_eq!(s.stats().mean(), &[1.0]);
        assert!(s.scale_row(1, &mut [1.0, 2.0], &[false]).is_err());
    }

    #[test]
    fn fragments_are_normalised_with_the_statistics_of_the_current_version() {
        let mut asm = BatchAssembler::new(&config(), OD, AD, 1).expect("config");
        let (f1, f2) = (fragment(1, 0, 2, 4, 1), fragment(1, 0, 2, 4, 2));
        assert_eq!(
            asm.add(&f1).expect("valid"),
            Verdict::Accepted {
                steps: 8,
                frames: 8,
                lag: 0
            }
        );
        assert_eq!(
            asm.add(&f2).expect("valid"),
            Verdict::Accepted {
                steps: 8,
                frames: 8,
                lag: 0
            }
        );
        // Version 0's statistics are empty: the stored observations are the raw ones (up to
        // ε), although the running statistics have moved since f1.
        let stored = &asm.batch.obs[8 * OD..];
        for (s, r) in stored.iter().zip(&f2.observations) {
            assert!((s - r.clamp(-10.0, 10.0)).abs() < 1e-4);
        }
        assert!(asm.ready());
        asm.update().expect("update");
        assert_eq!((asm.version(), asm.pending()), (1, 0));

        // Version 1 was published with the statistics of f1 and f2.
        let mut want = ObsNormalizer::new(OD, 10.0, 1e-8);
        want.update(&f1.observations).expect("shapes");
        want.update(&f2.observations).expect("shapes");
        assert_eq!(asm.bundle().obs_norm.as_ref(), Some(&want));
        let f3 = fragment(1, 1, 2, 4, 3);
        assert_eq!(
            asm.add(&f3).expect("valid"),
            Verdict::Accepted {
                steps: 8,
                frames: 8,
                lag: 0
            }
        );
        let mut norm = vec![0.0; f3.observations.len()];
        want.normalize(&f3.observations, &mut norm).expect("shapes");
        assert_eq!(&asm.batch.obs[..], &norm[..]);
        // A version-0 fragment is one version behind: still inside the lag limit of 1, and
        // normalised as the current policy sees it, with version 1's statistics, not with
        // the (empty) ones its actor used.
        let f4 = fragment(2, 0, 2, 4, 4);
        assert_eq!(
            asm.add(&f4).expect("valid"),
            Verdict::Accepted {
                steps: 8,
                frames: 8,
                lag: 1
            }
        );
        want.normalize(&f4.observations, &mut norm).expect("shapes");
        assert_eq!(&asm.batch.obs[8 * OD..], &norm[..]);
        let raw_clipped: Vec<f32> = f4
            .observations
            .iter()
            .map(|r| r.clamp(-10.0, 10.0))
            .collect();
        assert!(
            asm.batch.obs[8 * OD..]
                .iter()
                .zip(&raw_clipped)
                .any(|(s, r)| (s - r).abs() > 1e-3),
            "version 1's statistics differ from version 0's"
        );
        asm.update().expect("update");
        assert_eq!(
            asm.add(&fragment(1, 0, 2, 4, 5)).expect("valid"),
            Verdict::Stale { lag: 2 }
        );
        assert_eq!(asm.env_steps(), 32, "stale steps are not counted");
        assert!(asm.add(&fragment(1, 3, 2, 4, 6)).is_err(), "future version");
    }

    #[test]
    fn advantages_follow_termination_truncation_and_bootstrap() {
        let mut cfg = config();
        cfg.normalize = NormalizeConfig::default();
        let mut asm = BatchAssembler::new(&cfg, OD, AD, 1).expect("config");
        let f = fragment(1, 0, 2, 4, 9);
        asm.add(&f).expect("valid");
        let policy = asm.learner.policy().clone();
        let mut cache = PolicyCache::default();
        let mut value = |obs: &[f32]| {
            policy.forward_critic(obs, &mut cache).expect("shape");
            cache.values().to_vec()
        };
        let v = value(&f.observations);
        let boot = value(&f.bootstrap_observations);
        let fin = value(&f.final_observations[0].observation)[0];
        let (g, b) = (cfg.ppo.gamma, &asm.batch);
        assert_eq!(b.values, v);
        // Env 0 fell at step 1: no bootstrap there.
        let i = 2;
        assert!((b.advantages[i] - (f.rewards[i] - v[i])).abs() < 1e-5);
        // Env 1 hit the time limit at the last step: bootstrap from the final observation.
        let i = 7;
        assert!((b.advantages[i] - (f.rewards[i] + g * fin - v[i])).abs() < 1e-5);
        // Env 0 runs on past the fragment: bootstrap from the bootstrap observation.
        let i = 6;
        assert!((b.advantages[i] - (f.rewards[i] + g * boot[0] - v[i])).abs() < 1e-5);
        for k in 0..b.len() {
            assert!((b.returns[k] - b.advantages[k] - b.values[k]).abs() < 1e-5);
        }
    }

    #[test]
    fn the_budget_flushes_a_partial_batch_once() {
        let mut cfg = config();
        cfg.total_timesteps = 24;
        let mut asm = BatchAssembler::new(&cfg, OD, AD, 1).expect("config");
        for seed in 0..2 {
            asm.add(&fragment(1, 0, 2, 4, seed)).expect("valid");
        }
        assert!(asm.ready() && !asm.finished());
        asm.update().expect("update");
        asm.add(&fragment(1, 1, 2, 4, 7)).expect("valid");
        assert!(
            asm.finished() && asm.ready(),
            "8 leftover samples are trained on"
        );
        let stats = asm.update().expect("update");
        assert!(stats.policy_loss.is_finite());
        assert!(asm.finished() && !asm.ready());
        assert_eq!(asm.bundle().version, 2);
    }

    #[test]
    fn the_difficulty_follows_the_obstacle_curriculum_with_the_env_steps_trained() {
        let mut cfg = config();
        let difficulty = |asm: &BatchAssembler| asm.variation().difficulty;
        assert_eq!(
            difficulty(&BatchAssembler::new(&cfg, OD, AD, 0).expect("config")),
            1.0
        );
        cfg.env_id = stride_common::env::EnvId::BipedalWalkerHardcore;
        cfg.total_timesteps = 64;
        cfg.train_env.obstacle_curriculum = Some(stride_common::config::ObstacleCurriculum {
            start_share: 0.0,
            full_at: 0.5,
        });
        let mut asm = BatchAssembler::new(&cfg, OD, AD, 0).expect("config");
        let mut seen = vec![difficulty(&asm)];
        for version in 0..3 {
            asm.add(&fragment(1, version, 2, 8, version))
                .expect("valid");
            asm.update().expect("update");
            seen.push(difficulty(&asm));
        }
        // 16 of the 32 steps it takes to reach Hardcore's terrain per update.
        assert_eq!(seen, [0.0, 0.5, 1.0, 1.0]);
        let resumed = BatchAssembler::resume(&cfg, OD, AD, 0, asm.state()).expect("fits");
        assert_eq!(difficulty(&resumed), 1.0);
    }

    #[test]
    fn a_resumed_assembler_trains_exactly_like_the_uninterrupted_one() {
        let cfg = config();
        let mut a = BatchAssembler::new(&cfg, OD, AD, 0).expect("config");
        for seed in 0..2 {
            a.add(&fragment(1, 0, 2, 4, seed)).expect("valid");
        }
        a.update().expect("update");
        let mut b = BatchAssembler::resume(&cfg, OD, AD, 0, a.state()).expect("resume");
        assert_eq!(b.state(), a.state());
        for asm in [&mut a, &mut b] {
            for seed in 2..4 {
                asm.add(&fragment(1, 1, 2, 4, seed)).expect("valid");
            }
            asm.update().expect("update");
        }
        assert_eq!(a.bundle(), b.bundle(), "weights, statistics and version");
        assert_eq!(a.state(), b.state(), "optimiser, generator and streams too");

        let mut other = cfg.clone();
        other.policy.hidden_sizes = vec![4];
        assert!(matches!(
            BatchAssembler::resume(&other, OD, AD, 0, a.state()),
            Err(Error::StateMismatch(_))
        ));
    }

    #[test]
    fn a_fall_is_trained_with_the_configured_penalty_and_nothing_else_changes() {
        use stride_common::rollout::EpisodeSummary;
        let summary = |env: usize, outcome: Outcome| EpisodeSummary {
            env,
            seed: 0,
            episode_return: -90.0,
            length: 2,
            outcome,
            final_x: 1.0,
        };
        // Env 0 falls at step 1; env 1 reaches the time limit at the last step.
        let mut f = fragment(1, 0, 2, 4, 3);
        f.episodes = vec![summary(0, Outcome::Fell), summary(1, Outcome::TimeLimit)];
        f.rewards[2] = -100.0;
        let advantages = |penalty: Option<f32>, f: &Fragment| {
            let mut cfg = config();
            cfg.normalize.reward = false;
            cfg.train_env.fall_penalty = penalty;
            let mut asm = BatchAssembler::new(&cfg, OD, AD, 0).expect("config");
            asm.add(f).expect("valid");
            (asm.batch.advantages.clone(), asm.batch.values.clone())
        };
        let (plain, values) = advantages(None, &f);
        let (shrunk, _) = advantages(Some(-10.0), &f);
        // The fall's own step bootstraps from nothing: its advantage is the reward minus its
        // value, and only the steps up to it in env 0 see the change.
        assert!((plain[2] - (-100.0 - values[2])).abs() < 1e-4);
        assert!((shrunk[2] - (-10.0 - values[2])).abs() < 1e-4);
        assert_ne!(plain[0], shrunk[0], "the step before the fall");
        assert_eq!(plain[1..2], shrunk[1..2], "env 1");
        assert_eq!(plain[3..], shrunk[3..], "after the fall, and env 1");
        // A termination that reached its goal keeps the env's reward.
        f.episodes[0].outcome = Outcome::Finished;
        assert_eq!(advantages(Some(-10.0), &f).0, plain);
    }

    #[test]
    fn a_run_started_from_a_trained_policy_takes_over_its_policy_and_statistics_only() {
        let cfg = config();
        let mut trained = BatchAssembler::new(&cfg, OD, AD, 0).expect("config");
        for seed in 0..2 {
            trained.add(&fragment(1, 0, 2, 4, seed)).expect("valid");
        }
        trained.update().expect("update");
        let saved = trained.state();
        let mut target = cfg.clone();
        target.seed = 99;
        target.total_timesteps = 5000;
        let start = |keep: bool| {
            let init = InitFrom {
                bundle: saved.bundle.clone(),
                optimizer: keep.then(|| saved.optimizer.clone()),
            };
            BatchAssembler::init_from(&target, OD, AD, 0, init).expect("fits")
        };
        let fresh = BatchAssembler::new(&target, OD, AD, 0).expect("config");
        for keep in [false, true] {
            let asm = start(keep);
            let state = asm.state();
            assert_eq!(
                state.bundle.policy, saved.bundle.policy,
                "weights and log-std"
            );
            assert_eq!(state.bundle.obs_norm, saved.bundle.obs_norm);
            assert_eq!(state.bundle.return_stats, saved.bundle.return_stats);
            assert_eq!((state.bundle.version, state.env_steps), (0, 0));
            assert!(state.return_streams.is_empty(), "streams are per run");
            let (o, f) = (&state.optimizer, fresh.state().optimizer);
            assert_eq!((&o.rng, o.updates), (&f.rng, 0), "this run's shuffling");
            if keep {
                assert_eq!(
                    (o.adam_steps, &o.adam_m, &o.adam_v),
                    (
                        saved.optimizer.adam_steps,
                        &saved.optimizer.adam_m,
                        &saved.optimizer.adam_v
                    )
                );
            } else {
                assert_eq!((o.adam_steps, &o.adam_m), (0, &f.adam_m), "fresh Adam");
            }
        }
        // The observations of the new run are normalised with the trained statistics.
        let mut asm = start(false);
        let f = fragment(1, 0, 2, 4, 5);
        asm.add(&f).expect("valid");
        let mut expect = vec![0.0; f.observations.len()];
        let norm = saved.bundle.obs_norm.as_ref().expect("stats");
        norm.normalize(&f.observations, &mut expect).expect("shape");
        assert_eq!(asm.batch.obs, expect);

        let mut other = target.clone();
        other.policy.hidden_sizes = vec![4];
        let init = InitFrom {
            bundle: saved.bundle.clone(),
            optimizer: None,
        };
        assert!(matches!(
            BatchAssembler::init_from(&other, OD, AD, 0, init.clone()),
            Err(Error::StateMismatch(m)) if m.contains("config asks for")
        ));
        let mut other = target.clone();
        other.normalize.obs = false;
        assert!(matches!(
            BatchAssembler::init_from(&other, OD, AD, 0, init),
            Err(Error::StateMismatch(m)) if m.contains("normalisation")
        ));
    }

    #[test]
    fn an_older_policys_fragment_is_weighted_to_the_current_one() {
        let mut cfg = config();
        cfg.normalize = NormalizeConfig::default();
        let mut asm = BatchAssembler::new(&cfg, OD, AD, 2).expect("config");
        // On-policy: the actor's own log-probs, weight 1, plain GAE, all bit for bit.
        let f1 = fragment(1, 0, 2, 4, 1);
        asm.add(&f1).expect("valid");
        assert_eq!(asm.batch.log_probs, f1.log_probs);
        assert_eq!(asm.batch.weights, vec![1.0; 8]);
        let (mut adv, mut ret) = (vec![0.0; 8], vec![0.0; 8]);
        let policy = asm.learner.policy().clone();
        let mut cache = PolicyCache::default();
        let mut value = |obs: &[f32]| {
            policy.forward_critic(obs, &mut cache).expect("shape");
            cache.values().to_vec()
        };
        let mut final_values = vec![0.0; 8];
        final_values[7] = value(&f1.final_observations[0].observation)[0];
        let on_policy = GaeInputs {
            num_envs: 2,
            rewards: &f1.rewards,
            values: &value(&f1.observations),
            terminated: &f1.terminated,
            truncated: &f1.truncated,
            final_values: &final_values,
            last_values: &value(&f1.bootstrap_observations),
            ratios: None,
        };
        compute_gae(
            &on_policy,
            cfg.ppo.gamma,
            cfg.ppo.gae_lambda,
            &mut adv,
            &mut ret,
        )
        .expect("shapes");
        assert_eq!((&asm.batch.advantages, &asm.batch.returns), (&adv, &ret));
        asm.add(&fragment(1, 0, 2, 4, 2)).expect("valid");
        asm.update().expect("update");

        // A version-0 fragment at version 1, its behaviour log-probs 0.5 above or below the
        // current policy's.
        let mut f = fragment(2, 0, 2, 4, 3);
        let policy = asm.learner.policy().clone();
        policy
            .forward_actor(&f.observations, &mut cache)
            .expect("shape");
        let mut prox = vec![0.0; 8];
        gaussian::log_probs(cache.means(), policy.log_std(), &f.actions, &mut prox);
        let shift = |k: usize| if k.is_multiple_of(2) { 0.5f32 } else { -0.5 };
        f.log_probs = prox.iter().enumerate().map(|(k, p)| p + shift(k)).collect();
        let kl_of = |f: &Fragment| {
            prox.iter()
                .zip(&f.log_probs)
                .map(|(p, mu)| {
                    let r = f64::from((p - mu).exp());
                    r - 1.0 - r.ln()
                })
                .sum::<f64>()
                / 8.0
        };
        let kl = kl_of(&f);
        // Past a KL bound: dropped, and nothing of it is used.
        asm.set_max_behaviour_kl(Some((kl * 0.9) as f32));
        let steps = asm.env_steps();
        match asm.add(&f).expect("valid") {
            Verdict::Diverged { lag: 1, kl: got } => assert!((f64::from(got) - kl).abs() < 1e-5),
            other => panic!("{other:?}"),
        }
        assert_eq!((asm.env_steps(), asm.pending()), (steps, 0));
        asm.set_max_behaviour_kl(Some((kl * 1.1) as f32));
        assert_eq!(
            asm.add(&f).expect("valid"),
            Verdict::Accepted {
                steps: 8,
                frames: 8,
                lag: 1
            }
        );
        assert_eq!(
            asm.batch.log_probs, prox,
            "the proximal policy is the current one"
        );
        for (k, &w) in asm.batch.weights.iter().enumerate() {
            let want = if shift(k) > 0.0 { (-0.5f32).exp() } else { 1.0 };
            assert!((w - want).abs() < 1e-6, "weight {k}: {w} vs {want}");
        }
        // V-trace: the targets differ from plain GAE's on the same values.
        let (values, b) = (asm.batch.values.clone(), &asm.batch);
        let mut final_values = vec![0.0; 8];
        policy
            .forward_critic(&f.final_observations[0].observation, &mut cache)
            .expect("shape");
        final_values[7] = cache.values()[0];
        policy
            .forward_critic(&f.bootstrap_observations, &mut cache)
            .expect("shape");
        let last = cache.values().to_vec();
        let ratios: Vec<f32> = prox
            .iter()
            .zip(&f.log_probs)
            .map(|(p, mu)| (p - mu).exp())
            .collect();
        let inp = GaeInputs {
            num_envs: 2,
            rewards: &f.rewards,
            values: &values,
            terminated: &f.terminated,
            truncated: &f.truncated,
            final_values: &final_values,
            last_values: &last,
            ratios: Some(&ratios),
        };
        compute_gae(&inp, cfg.ppo.gamma, cfg.ppo.gae_lambda, &mut adv, &mut ret).expect("shapes");
        assert_eq!((&b.advantages, &b.returns), (&adv, &ret));
        let (mut plain_adv, mut plain_ret) = (vec![0.0; 8], vec![0.0; 8]);
        compute_gae(
            &GaeInputs {
                ratios: None,
                ..inp
            },
            cfg.ppo.gamma,
            cfg.ppo.gae_lambda,
            &mut plain_adv,
            &mut plain_ret,
        )
        .expect("shapes");
        assert_ne!(plain_ret, ret);
        // The update reports the stale share and their mean KL.
        let stats = asm.update().expect("update");
        assert_eq!(stats.stale_share, 1.0);
        assert!((f64::from(stats.behaviour_kl) - kl).abs() < 1e-5);
    }

    #[test]
    fn a_stale_fragment_with_an_infinite_ratio_is_dropped_before_anything_takes_it_in() {
        // Normalisation on, so a fragment taken in half would move the statistics.
        let cfg = config();
        let mut asm = BatchAssembler::new(&cfg, OD, AD, 1).expect("config");
        for seed in [1, 2] {
            asm.add(&fragment(1, 0, 2, 4, seed)).expect("valid");
        }
        asm.update().expect("update");
        let before = asm.state();
        // Behaviour log-probs no policy gives these actions: π_prox/μ overflows to infinity
        // (or, the other way, to 0). No KL bound is set, and the fragment is dropped anyway.
        for log_prob in [-1e4, 1e4] {
            let mut f = fragment(1, 0, 2, 4, 3);
            f.log_probs = vec![log_prob; 8];
            match asm.add(&f).expect("valid") {
                Verdict::Diverged { lag: 1, kl } => assert!(!kl.is_finite(), "{kl}"),
                other => panic!("{log_prob}: {other:?}"),
            }
        }
        assert_eq!(asm.pending(), 0);
        assert!(
            asm.state() == before,
            "statistics, reward streams and steps untouched"
        );
        // Nor is it counted among the stale samples of the next update.
        for seed in [4, 5] {
            asm.add(&fragment(1, 1, 2, 4, seed)).expect("valid");
        }
        assert_eq!(asm.update().expect("update").stale_share, 0.0);
    }
}
