//! Training configuration: every hyperparameter of a run in one serde struct, loadable from
//! TOML and validated in one place. Shared by the learner (PPO) and the actors (env count,
//! rollout length, normalisation).
//!
//! Defaults are Stable-Baselines3's PPO defaults where it has one; presets live in
//! `deploy/configs/*.toml`.

use serde::{Deserialize, Serialize};

use crate::env::{EnvId, Randomization, Variation};
use crate::error::Error;
use crate::policy::{MAX_STACK_OR_REPEAT, PolicySpec};

/// One training run's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The environment, by Gymnasium id (`BipedalWalker-v3`, `BipedalWalkerHardcore-v3`,
    /// `LunarLanderContinuous-v3`); an unknown id is an error when the config is read.
    pub env_id: EnvId,
    /// Master seed: initialisation, action sampling, env resets and minibatch order derive
    /// from it, so one seed reproduces a run.
    pub seed: u64,
    /// Env steps to train for, summed over all envs.
    pub total_timesteps: u64,
    /// Parallel env copies (over all actors).
    pub num_envs: usize,
    /// Steps each env contributes to one rollout (SB3's `n_steps`).
    pub num_steps: usize,
    /// Network shape and initialisation.
    pub policy: PolicyConfig,
    /// The PPO update.
    pub ppo: PpoConfig,
    /// Observation and reward normalisation.
    pub normalize: NormalizeConfig,
    /// What training changes about the experience it learns from.
    pub train_env: TrainEnvConfig,
}

/// What training changes about the experience it learns from, never the env or the reward a
/// policy is scored on: `stride eval`, the closing evaluation and the episode returns a run
/// reports are always the env's own.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainEnvConfig {
    /// The reward the last step of a fall is trained with, instead of the env's own (−100
    /// for the walker's fall and the lander's crash): the step that ends an episode the env
    /// terminated without reaching its goal (outcome `Fell`). Absent: the env's. Hardcore's
    /// off-policy record-holders train with a smaller one (e.g. −10), so that the critic is
    /// not dominated by falls. At most 0.
    pub fall_penalty: Option<f32>,
    /// An obstacle curriculum for BipedalWalkerHardcore-v3 (`[train_env.obstacle_curriculum]`):
    /// training episodes start with fewer obstacles, their share rising with the run's
    /// progress to Hardcore's own terrain. Absent: Hardcore's terrain throughout.
    pub obstacle_curriculum: Option<ObstacleCurriculum>,
    /// Domain randomisation for the walker envs (`[train_env.randomize]`, keys `mass`,
    /// `friction`, `torque`, each the half-width of a per-episode uniform scale factor, at
    /// most 0.5; absent keys 0): each training episode's physics is scaled by factors drawn
    /// from its seed ([`crate::env::Randomization`]). Absent: Gymnasium's physics throughout.
    pub randomize: Option<Randomization>,
}

/// The share of Hardcore's grass stretches followed by an obstacle (stump, stairs or pit) in
/// training episodes: `start_share` at the run's start, rising linearly with env steps to 1
/// (Hardcore's terrain, seed for seed Gymnasium's) at `full_at` of `total_timesteps`, and 1
/// from there on. An episode keeps the share it started with; evaluation always uses 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleCurriculum {
    /// The share at the start, in [0, 1].
    pub start_share: f32,
    /// The fraction of `total_timesteps` by which the share has risen to 1, in (0, 1].
    pub full_at: f64,
}

impl ObstacleCurriculum {
    /// The share after `env_steps` of a `total_timesteps` budget.
    pub fn share_at(&self, env_steps: u64, total_timesteps: u64) -> f32 {
        let progress = env_steps as f64 / (total_timesteps.max(1) as f64 * self.full_at);
        let start = f64::from(self.start_share);
        (start + (1.0 - start) * progress.min(1.0)) as f32
    }
}

/// Network shape and initialisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Hidden layer widths of both actor and critic (tanh).
    pub hidden_sizes: Vec<usize>,
    /// Initial value of the state-independent log standard deviation.
    pub log_std_init: f32,
    /// Observations stacked into the policy's input, 1 to 16 (default 1): the last
    /// `obs_stack` observations the policy decided on, oldest first, concatenated; at an
    /// episode's start the stack holds copies of its first observation. Observation
    /// normalisation covers the whole stacked input. Part of the policy: checkpoints and
    /// exports keep it, and `stride eval`, `render` and the closing evaluation apply it.
    pub obs_stack: usize,
    /// Env frames each decision is applied for, 1 to 16 (default 1); fewer when the episode
    /// ends first. The decision's reward is the sum of its frames' rewards, `ppo.gamma`
    /// discounts per decision, and `num_steps` counts decisions; `total_timesteps`, the
    /// run's env steps and the episode returns and lengths count env frames. Part of the
    /// policy, like `obs_stack`.
    pub action_repeat: usize,
}

/// Hyperparameters of the PPO update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Discount factor.
    pub gamma: f32,
    /// GAE λ.
    pub gae_lambda: f32,
    /// Passes over each rollout.
    pub n_epochs: usize,
    /// Samples per gradient step (SB3's `batch_size`).
    pub minibatch_size: usize,
    /// Adam learning rate (the initial one when annealed).
    pub learning_rate: f32,
    /// Anneal the learning rate linearly to 0 over `total_timesteps`.
    pub anneal_lr: bool,
    /// Clip range ε of the probability ratio (initial value when annealed).
    pub clip_range: f32,
    /// Anneal the clip range linearly to 0 over `total_timesteps`.
    pub anneal_clip_range: bool,
    /// Clip range of the value prediction around the rollout's value; absent = no clipping.
    pub clip_range_vf: Option<f32>,
    /// Normalise advantages per minibatch.
    pub normalize_advantage: bool,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Stop the epoch loop once a minibatch's approximate KL exceeds 1.5 × this; absent =
    /// never stop early.
    pub target_kl: Option<f32>,
    /// Adam ε (1e-5 for PPO, rather than PyTorch's 1e-8).
    pub adam_eps: f32,
}

/// Observation and reward normalisation (SB3's `VecNormalize`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NormalizeConfig {
    /// Normalise observations by running mean and variance.
    pub obs: bool,
    /// Scale rewards by the running std of the discounted return (discounted by `ppo.gamma`).
    pub reward: bool,
    /// Clip of normalised observations.
    pub clip_obs: f32,
    /// Clip of scaled rewards.
    pub clip_reward: f32,
    /// ε under the square roots.
    pub epsilon: f32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            env_id: EnvId::BipedalWalker,
            seed: 0,
            total_timesteps: 1_000_000,
            num_envs: 1,
            num_steps: 2048,
            policy: PolicyConfig::default(),
            ppo: PpoConfig::default(),
            normalize: NormalizeConfig::default(),
            train_env: TrainEnvConfig::default(),
        }
    }
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![64, 64],
            log_std_init: 0.0,
            obs_stack: 1,
            action_repeat: 1,
        }
    }
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            gae_lambda: 0.95,
            n_epochs: 10,
            minibatch_size: 64,
            learning_rate: 3e-4,
            anneal_lr: false,
            clip_range: 0.2,
            anneal_clip_range: false,
            clip_range_vf: None,
            normalize_advantage: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: None,
            adam_eps: 1e-5,
        }
    }
}

impl Default for NormalizeConfig {
    fn default() -> Self {
        Self {
            obs: false,
            reward: false,
            clip_obs: 10.0,
            clip_reward: 10.0,
            epsilon: 1e-8,
        }
    }
}

fn invalid(field: &str, reason: String) -> Error {
    Error::InvalidConfig {
        field: field.into(),
        reason,
    }
}

fn positive(field: &str, v: f32) -> Result<(), Error> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a positive finite number, got {v}"),
        ))
    }
}

fn non_negative(field: &str, v: f32) -> Result<(), Error> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number ≥ 0, got {v}"),
        ))
    }
}

fn at_least_one(field: &str, v: usize) -> Result<(), Error> {
    if v >= 1 {
        Ok(())
    } else {
        Err(invalid(field, "must be at least 1, got 0".into()))
    }
}

impl TrainConfig {
    /// Parses TOML and validates the result. Unknown keys are errors that name the key.
    pub fn from_toml_str(text: &str) -> Result<Self, Error> {
        let cfg: Self = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Samples per rollout: `num_envs × num_steps`.
    pub fn batch_size(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// The policy shape for an env with the given widths: its input is `policy.obs_stack`
    /// observations of `obs_dim` values, and it repeats each decision `policy.action_repeat`
    /// times.
    pub fn policy_spec(&self, obs_dim: usize, act_dim: usize) -> PolicySpec {
        PolicySpec::stacked(
            obs_dim,
            act_dim,
            self.policy.hidden_sizes.clone(),
            self.policy.obs_stack,
            self.policy.action_repeat,
        )
    }

    /// Checks every value; the error names the first offending field by its TOML path.
    pub fn validate(&self) -> Result<(), Error> {
        at_least_one("num_envs", self.num_envs)?;
        at_least_one("num_steps", self.num_steps)?;
        if self.total_timesteps == 0 {
            return Err(invalid(
                "total_timesteps",
                "must be at least 1, got 0".into(),
            ));
        }
        if self.policy.hidden_sizes.is_empty() || self.policy.hidden_sizes.contains(&0) {
            return Err(invalid(
                "policy.hidden_sizes",
                format!(
                    "must be a non-empty list of positive widths, got {:?}",
                    self.policy.hidden_sizes
                ),
            ));
        }
        if !self.policy.log_std_init.is_finite() {
            return Err(invalid(
                "policy.log_std_init",
                format!("must be finite, got {}", self.policy.log_std_init),
            ));
        }
        for (field, v) in [
            ("policy.obs_stack", self.policy.obs_stack),
            ("policy.action_repeat", self.policy.action_repeat),
        ] {
            if !(1..=MAX_STACK_OR_REPEAT).contains(&v) {
                return Err(invalid(
                    field,
                    format!("must be in 1..={MAX_STACK_OR_REPEAT}, got {v}"),
                ));
            }
        }
        self.ppo.validate(self.batch_size())?;
        self.normalize.validate()?;
        self.train_env.validate()?;
        if self.train_env.randomize.is_some() && self.env_id.walker().is_none() {
            return Err(invalid(
                "train_env.randomize",
                format!(
                    "is for the walker envs (their physics), not {}",
                    self.env_id
                ),
            ));
        }
        if self.train_env.obstacle_curriculum.is_some()
            && self.env_id != EnvId::BipedalWalkerHardcore
        {
            return Err(invalid(
                "train_env.obstacle_curriculum",
                format!(
                    "is for {} (its obstacles), not {}",
                    EnvId::BipedalWalkerHardcore,
                    self.env_id
                ),
            ));
        }
        Ok(())
    }
}

/// The largest half-width of a randomised scale factor: factors stay in [0.5, 1.5].
const MAX_RANDOMIZATION: f32 = 0.5;

impl TrainEnvConfig {
    /// How actors' envs start episodes after `env_steps` of a `total_timesteps` budget: the
    /// obstacle curriculum's share as the difficulty, and the randomisation.
    pub fn variation_at(&self, env_steps: u64, total_timesteps: u64) -> Variation {
        Variation {
            difficulty: self
                .obstacle_curriculum
                .as_ref()
                .map_or(1.0, |c| c.share_at(env_steps, total_timesteps)),
            randomize: self.randomize.unwrap_or_default(),
        }
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), Error> {
        if let Some(p) = self.fall_penalty
            && !(p.is_finite() && p <= 0.0)
        {
            return Err(invalid(
                "train_env.fall_penalty",
                format!("must be a finite number ≤ 0, got {p}"),
            ));
        }
        if let Some(r) = &self.randomize {
            for (field, w) in [
                ("train_env.randomize.mass", r.mass),
                ("train_env.randomize.friction", r.friction),
                ("train_env.randomize.torque", r.torque),
            ] {
                if !(0.0..=MAX_RANDOMIZATION).contains(&w) {
                    return Err(invalid(
                        field,
                        format!("must be in [0, {MAX_RANDOMIZATION}], got {w}"),
                    ));
                }
            }
        }
        if let Some(c) = &self.obstacle_curriculum {
            if !(0.0..=1.0).contains(&c.start_share) {
                return Err(invalid(
                    "train_env.obstacle_curriculum.start_share",
                    format!("must be in [0, 1], got {}", c.start_share),
                ));
            }
            if !(c.full_at > 0.0 && c.full_at <= 1.0) {
                return Err(invalid(
                    "train_env.obstacle_curriculum.full_at",
                    format!("must be in (0, 1], got {}", c.full_at),
                ));
            }
        }
        Ok(())
    }
}

impl PpoConfig {
    /// Checks every value against a rollout of `batch_size` samples.
    pub fn validate(&self, batch_size: usize) -> Result<(), Error> {
        let p = &self;
        if !(p.gamma.is_finite() && p.gamma > 0.0 && p.gamma <= 1.0) {
            return Err(invalid(
                "ppo.gamma",
                format!("must be in (0, 1], got {}", p.gamma),
            ));
        }
        if !(p.gae_lambda.is_finite() && (0.0..=1.0).contains(&p.gae_lambda)) {
            return Err(invalid(
                "ppo.gae_lambda",
                format!("must be in [0, 1], got {}", p.gae_lambda),
            ));
        }
        at_least_one("ppo.n_epochs", p.n_epochs)?;
        at_least_one("ppo.minibatch_size", p.minibatch_size)?;
        if p.minibatch_size > batch_size {
            return Err(invalid(
                "ppo.minibatch_size",
                format!(
                    "{} is larger than the rollout (num_envs × num_steps = {batch_size})",
                    p.minibatch_size
                ),
            ));
        }
        positive("ppo.learning_rate", p.learning_rate)?;
        positive("ppo.clip_range", p.clip_range)?;
        if let Some(c) = p.clip_range_vf {
            positive("ppo.clip_range_vf", c)?;
        }
        non_negative("ppo.ent_coef", p.ent_coef)?;
        non_negative("ppo.vf_coef", p.vf_coef)?;
        positive("ppo.max_grad_norm", p.max_grad_norm)?;
        if let Some(k) = p.target_kl {
            positive("ppo.target_kl", k)?;
        }
        positive("ppo.adam_eps", p.adam_eps)
    }
}

impl NormalizeConfig {
    /// Checks the clips and ε.
    pub fn validate(&self) -> Result<(), Error> {
        positive("normalize.clip_obs", self.clip_obs)?;
        positive("normalize.clip_reward", self.clip_reward)?;
        positive("normalize.epsilon", self.epsilon)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WALKER: &str = include_str!("../../deploy/configs/bipedal-walker.toml");
    const HARDCORE: &str = include_str!("../../deploy/configs/bipedal-walker-hardcore.toml");

    #[test]
    fn an_obstacle_curriculum_rises_to_hardcore_and_is_refused_elsewhere_or_out_of_range() {
        let hardcore = "env_id = \"BipedalWalkerHardcore-v3\"\ntotal_timesteps = 1000\n";
        let with = |table: &str| {
            TrainConfig::from_toml_str(&format!(
                "{hardcore}[train_env.obstacle_curriculum]\n{table}"
            ))
        };
        let c = with("start_share = 0.2\nfull_at = 0.5").expect("valid");
        let curriculum = c.train_env.obstacle_curriculum.expect("read");
        let at = |steps| curriculum.share_at(steps, c.total_timesteps);
        assert_eq!((at(0), at(500), at(1000)), (0.2, 1.0, 1.0));
        assert!((at(250) - 0.6).abs() < 1e-6, "{}", at(250));
        let plain = TrainConfig::from_toml_str(hardcore).expect("valid");
        assert_eq!(plain.train_env.obstacle_curriculum, None);
        for (table, field) in [
            ("start_share = 1.5\nfull_at = 0.5", "start_share"),
            ("start_share = -0.1\nfull_at = 0.5", "start_share"),
            ("start_share = 0.2\nfull_at = 0.0", "full_at"),
            ("start_share = 0.2\nfull_at = 2.0", "full_at"),
        ] {
            let err = with(table).expect_err(table).to_string();
            assert!(err.contains(field), "{err}");
        }
        let err = with("start_share = 0.2")
            .expect_err("full_at missing")
            .to_string();
        assert!(err.contains("full_at"), "{err}");
        let err = TrainConfig::from_toml_str(
            "[train_env.obstacle_curriculum]\nstart_share = 0.2\nfull_at = 0.5",
        )
        .expect_err("v3 has no obstacles")
        .to_string();
        assert!(
            err.contains("obstacle_curriculum") && err.contains("BipedalWalker-v3"),
            "{err}"
        );
    }

    #[test]
    fn randomisation_is_read_for_walkers_with_absent_keys_zero_and_checked() {
        let c = TrainConfig::from_toml_str("[train_env.randomize]\nmass = 0.05\ntorque = 0.1")
            .expect("valid");
        let r = c.train_env.randomize.expect("read");
        assert_eq!((r.mass, r.friction, r.torque), (0.05, 0.0, 0.1));
        assert_eq!(c.train_env.variation_at(0, 10).randomize, r);
        assert_eq!(
            TrainConfig::default().train_env.variation_at(0, 10),
            Variation::default()
        );
        for (text, needle) in [
            (
                "[train_env.randomize]\nfriction = 0.6",
                "train_env.randomize.friction",
            ),
            (
                "[train_env.randomize]\nmass = -0.1",
                "train_env.randomize.mass",
            ),
            ("[train_env.randomize]\ngravity = 0.1", "gravity"),
            (
                "env_id = \"LunarLanderContinuous-v3\"\n[train_env.randomize]\nmass = 0.1",
                "walker envs",
            ),
        ] {
            let err = TrainConfig::from_toml_str(text)
                .expect_err(text)
                .to_string();
            assert!(err.contains(needle), "{text}: {err}");
        }
    }

    #[test]
    fn a_fall_penalty_is_read_and_a_positive_one_refused() {
        let c = TrainConfig::from_toml_str("[train_env]\nfall_penalty = -10.0").expect("valid");
        assert_eq!(c.train_env.fall_penalty, Some(-10.0));
        assert_eq!(TrainConfig::default().train_env.fall_penalty, None);
        let err = TrainConfig::from_toml_str("[train_env]\nfall_penalty = 5.0")
            .expect_err("a reward for falling")
            .to_string();
        assert!(err.contains("train_env.fall_penalty"), "{err}");
    }

    #[test]
    fn obs_stack_and_action_repeat_are_read_into_the_spec_and_range_checked() {
        let c = TrainConfig::from_toml_str("[policy]\nobs_stack = 3\naction_repeat = 2")
            .expect("valid");
        let spec = c.policy_spec(24, 4);
        assert_eq!(
            (spec.obs_dim, spec.obs_stack, spec.action_repeat),
            (72, 3, 2)
        );
        let d = TrainConfig::default();
        assert_eq!((d.policy.obs_stack, d.policy.action_repeat), (1, 1));
        assert_eq!(d.policy_spec(24, 4), PolicySpec::new(24, 4, vec![64, 64]));
        for (text, field) in [
            ("[policy]\nobs_stack = 0", "policy.obs_stack"),
            ("[policy]\nobs_stack = 17", "policy.obs_stack"),
            ("[policy]\naction_repeat = 0", "policy.action_repeat"),
            ("[policy]\naction_repeat = 99", "policy.action_repeat"),
        ] {
            assert_eq!(err_field(text), field, "{text}");
        }
        let msg = TrainConfig::from_toml_str("[policy]\naction_repeat = 99")
            .expect_err("out of range")
            .to_string();
        assert!(msg.contains("1..=16") && msg.contains("99"), "{msg}");
    }

    #[test]
    fn an_unknown_env_id_is_refused_when_read() {
        let err = TrainConfig::from_toml_str("env_id = \"CartPole-v1\"\n").expect_err("unknown");
        let text = err.to_string();
        assert!(
            text.contains("CartPole-v1") && text.contains("BipedalWalker-v3"),
            "{text}"
        );
        let lander = TrainConfig::from_toml_str("env_id = \"LunarLanderContinuous-v3\"\n")
            .expect("registered");
        assert_eq!(lander.env_id, EnvId::LunarLanderContinuous);
    }

    #[test]
    fn walker_preset_parses_to_the_zoo_values_with_a_smaller_initial_noise_and_shorter_rollouts() {
        let c = TrainConfig::from_toml_str(WALKER).expect("preset is valid");
        assert_eq!(c.env_id, EnvId::BipedalWalker);
        assert_eq!(
            (c.num_envs, c.num_steps, c.total_timesteps),
            (32, 1024, 5_000_000),
            "the zoo's 2048 steps halved"
        );
        assert_eq!(c.policy.hidden_sizes, vec![64, 64]);
        assert_eq!(c.policy.log_std_init, -1.0, "the zoo's 0.0 lowered");
        let p = &c.ppo;
        assert_eq!(
            (p.gamma, p.gae_lambda, p.n_epochs, p.minibatch_size),
            (0.999, 0.95, 10, 64)
        );
        assert_eq!(
            (p.learning_rate, p.clip_range, p.ent_coef, p.vf_coef),
            (3e-4, 0.18, 0.0, 0.5)
        );
        assert_eq!(
            (p.max_grad_norm, p.adam_eps, p.target_kl, p.clip_range_vf),
            (0.5, 1e-5, None, None)
        );
        assert!(!p.anneal_lr && !p.anneal_clip_range && p.normalize_advantage);
        assert!(c.normalize.obs && c.normalize.reward);
        assert_eq!(c.batch_size(), 32_768);
    }

    #[test]
    fn lander_preset_parses_with_the_zoo_settings() {
        let c = TrainConfig::from_toml_str(include_str!(
            "../../deploy/configs/lunar-lander-continuous.toml"
        ))
        .expect("preset is valid");
        assert_eq!(c.env_id, EnvId::LunarLanderContinuous);
        assert_eq!(
            (c.num_envs, c.num_steps, c.total_timesteps),
            (16, 1024, 2_000_000)
        );
        assert_eq!(
            (
                c.ppo.n_epochs,
                c.ppo.minibatch_size,
                c.ppo.gamma,
                c.ppo.gae_lambda,
                c.ppo.ent_coef
            ),
            (4, 64, 0.999, 0.98, 0.01)
        );
        assert!(!c.normalize.obs && !c.normalize.reward);
    }

    #[test]
    fn hardcore_preset_is_the_walker_preset_annealed_over_100m_with_a_smaller_fall_penalty() {
        let c = TrainConfig::from_toml_str(HARDCORE).expect("preset is valid");
        let v3 = TrainConfig::from_toml_str(WALKER).expect("preset is valid");
        assert_eq!(c.env_id, EnvId::BipedalWalkerHardcore);
        assert_eq!(c.total_timesteps, 100_000_000);
        assert!(c.ppo.anneal_lr && c.ppo.anneal_clip_range);
        assert_eq!(c.train_env.fall_penalty, Some(-10.0));
        assert_eq!(
            c.num_steps, 2048,
            "the zoo's rollout, which the v3 preset had when Hardcore's results were trained"
        );
        let as_v3 = TrainConfig {
            env_id: v3.env_id,
            total_timesteps: v3.total_timesteps,
            num_steps: v3.num_steps,
            ppo: PpoConfig {
                anneal_lr: false,
                anneal_clip_range: false,
                ..c.ppo.clone()
            },
            train_env: TrainEnvConfig::default(),
            ..c.clone()
        };
        assert_eq!(
            as_v3, v3,
            "the rest is the v3 preset's, which its policies were trained with"
        );
    }

    fn err_field(text: &str) -> String {
        match TrainConfig::from_toml_str(text) {
            Err(Error::InvalidConfig { field, .. }) => field,
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }

    #[test]
    fn invalid_values_are_rejected_naming_the_field() {
        assert_eq!(
            err_field("[ppo]\nlearning_rate = -0.1"),
            "ppo.learning_rate"
        );
        assert_eq!(
            err_field("num_envs = 2\nnum_steps = 16\n[ppo]\nminibatch_size = 64"),
            "ppo.minibatch_size"
        );
        assert_eq!(err_field("[ppo]\ngamma = 1.5"), "ppo.gamma");
        assert_eq!(err_field("[ppo]\ngae_lambda = -0.5"), "ppo.gae_lambda");
        assert_eq!(err_field("[ppo]\nclip_range = 0.0"), "ppo.clip_range");
        assert_eq!(err_field("[ppo]\ntarget_kl = -1.0"), "ppo.target_kl");
        assert_eq!(err_field("[ppo]\nent_coef = -0.01"), "ppo.ent_coef");
        assert_eq!(err_field("[ppo]\nn_epochs = 0"), "ppo.n_epochs");
        assert_eq!(err_field("num_envs = 0"), "num_envs");
        assert_eq!(
            err_field("[policy]\nhidden_sizes = []"),
            "policy.hidden_sizes"
        );
        assert_eq!(
            err_field("[normalize]\nclip_obs = -1.0"),
            "normalize.clip_obs"
        );
        let msg = TrainConfig::from_toml_str("[ppo]\nlearning_rate = -0.1")
            .map_err(|e| e.to_string())
            .err()
            .unwrap_or_default();
        assert!(
            msg.contains("ppo.learning_rate") && msg.contains("-0.1"),
            "{msg}"
        );
    }

    #[test]
    fn unknown_keys_are_rejected_naming_the_key() {
        for text in [
            "lerning_rate = 0.1",
            "[ppo]\nlerning_rate = 0.1",
            "[bogus]\nx = 1",
        ] {
            match TrainConfig::from_toml_str(text) {
                Err(Error::ConfigParse(e)) => {
                    let key = if text.contains("bogus") {
                        "bogus"
                    } else {
                        "lerning_rate"
                    };
                    assert!(e.to_string().contains(key), "{e}");
                }
                other => panic!("expected a parse error for {text:?}, got {other:?}"),
            }
        }
    }

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let c = TrainConfig::default();
        c.validate().expect("defaults are valid");
        let text = toml::to_string(&c).expect("serialises");
        assert_eq!(TrainConfig::from_toml_str(&text).expect("parses"), c);
    }
}
