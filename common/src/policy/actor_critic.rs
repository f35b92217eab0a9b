//! The Gaussian actor-critic: separate tanh MLPs for the action mean and the state value, a
//! learned state-independent log-std, all in one flat f32 parameter vector.

use std::ops::Range;

use super::gaussian;
use super::layout::ParamLayout;
use super::mlp::{Mlp, MlpCache};
use super::rng::rng_from_seed;
use crate::error::{Error, check_len};

/// Gain of the hidden layers' orthogonal initialisation (√2, the usual choice for tanh/ReLU).
pub const HIDDEN_GAIN: f64 = std::f64::consts::SQRT_2;
/// Gain of the policy head: small, so the initial mean action is close to zero.
pub const POLICY_HEAD_GAIN: f64 = 0.01;
/// Gain of the value head.
pub const VALUE_HEAD_GAIN: f64 = 1.0;

/// Most observations a policy may stack ([`PolicySpec::obs_stack`]) and most env frames one
/// decision may be repeated for ([`PolicySpec::action_repeat`]).
pub const MAX_STACK_OR_REPEAT: usize = 16;

/// The structure of a policy: input and output widths, the hidden widths shared by the actor
/// and the critic (tanh after each hidden layer), and how the policy meets the env.
///
/// The network's input is the last [`obs_stack`](Self::obs_stack) observations the policy
/// decided on, oldest first, concatenated: `obs_dim = obs_stack × env_obs_dim`. At an
/// episode's start the stack holds copies of its first observation. Each decision is applied
/// for [`action_repeat`](Self::action_repeat) env frames (fewer if the episode ends first).
/// Both are 1 for a policy that acts on each frame's observation alone.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PolicySpec {
    /// Network input width: `obs_stack ×` the env's observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Hidden layer widths, input side first (default `[64, 64]`).
    pub hidden: Vec<usize>,
    /// Observations stacked into the input, 1 to [`MAX_STACK_OR_REPEAT`].
    pub obs_stack: usize,
    /// Env frames each decision is applied for, 1 to [`MAX_STACK_OR_REPEAT`].
    pub action_repeat: usize,
}

impl PolicySpec {
    /// A spec with the given widths that acts on one observation per frame (`obs_stack` and
    /// `action_repeat` 1).
    pub fn new(obs_dim: usize, act_dim: usize, hidden: Vec<usize>) -> Self {
        Self {
            obs_dim,
            act_dim,
            hidden,
            obs_stack: 1,
            action_repeat: 1,
        }
    }

    /// A spec for an env of `env_obs_dim` observations that stacks `obs_stack` of them and
    /// repeats each decision for `action_repeat` frames.
    pub fn stacked(
        env_obs_dim: usize,
        act_dim: usize,
        hidden: Vec<usize>,
        obs_stack: usize,
        action_repeat: usize,
    ) -> Self {
        Self {
            obs_dim: env_obs_dim.saturating_mul(obs_stack),
            act_dim,
            hidden,
            obs_stack,
            action_repeat,
        }
    }

    /// The env's observation width: `obs_dim / obs_stack`.
    pub fn env_obs_dim(&self) -> usize {
        self.obs_dim / self.obs_stack.max(1)
    }

    /// Rejects zero widths, an empty hidden list, a stack or repeat outside
    /// 1..=[`MAX_STACK_OR_REPEAT`] and an input width that is not a whole number of stacked
    /// observations.
    pub fn validate(&self) -> Result<(), Error> {
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err(Error::InvalidSpec(format!(
                "obs_dim ({}) and act_dim ({}) must be positive",
                self.obs_dim, self.act_dim
            )));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(Error::InvalidSpec(format!(
                "hidden sizes must be a non-empty list of positive widths, got {:?}",
                self.hidden
            )));
        }
        for (name, v) in [
            ("obs_stack", self.obs_stack),
            ("action_repeat", self.action_repeat),
        ] {
            if !(1..=MAX_STACK_OR_REPEAT).contains(&v) {
                return Err(Error::InvalidSpec(format!(
                    "{name} must be in 1..={MAX_STACK_OR_REPEAT}, got {v}"
                )));
            }
        }
        if !self.obs_dim.is_multiple_of(self.obs_stack) {
            return Err(Error::InvalidSpec(format!(
                "obs_dim {} is not a multiple of obs_stack {}",
                self.obs_dim, self.obs_stack
            )));
        }
        Ok(())
    }

    fn sizes(&self, out: usize) -> Vec<usize> {
        let mut s = Vec::with_capacity(self.hidden.len() + 2);
        s.push(self.obs_dim);
        s.extend_from_slice(&self.hidden);
        s.push(out);
        s
    }
}

/// Scratch space for forward passes; reuse one per thread to avoid allocating per call.
#[derive(Clone, Debug, Default)]
pub struct PolicyCache {
    actor: MlpCache,
    critic: MlpCache,
}

impl PolicyCache {
    /// Action means of the last actor forward pass, `batch × act_dim`.
    pub fn means(&self) -> &[f32] {
        self.actor.output()
    }

    /// State values of the last critic forward pass, one per row.
    pub fn values(&self) -> &[f32] {
        self.critic.output()
    }
}

/// What the actor needs from one batched step: the sampled raw actions (unclipped; the env
/// clips), their log-probabilities and the critic's values.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActOutput {
    /// Raw Gaussian samples, `batch × act_dim`.
    pub actions: Vec<f32>,
    /// `log π(action | obs)` of each raw sample.
    pub log_probs: Vec<f32>,
    /// `V(obs)` per row.
    pub values: Vec<f32>,
}

/// A Gaussian actor-critic whose every parameter lives in one flat vector (see
/// [`ActorCritic::layout`]): actor layers, then `actor.log_std`, then critic layers.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorCritic {
    spec: PolicySpec,
    actor: Mlp,
    critic: Mlp,
    log_std: Range<usize>,
    layout: ParamLayout,
    params: Vec<f32>,
}

impl ActorCritic {
    /// A freshly initialised policy: orthogonal weights (gains [`HIDDEN_GAIN`],
    /// [`POLICY_HEAD_GAIN`], [`VALUE_HEAD_GAIN`]), zero biases, log-std 0. The same seed gives
    /// the same parameters.
    pub fn new(spec: PolicySpec, seed: u64) -> Result<Self, Error> {
        let n = Self::layout_for(&spec)?.len();
        let mut net = Self::from_params(spec, vec![0.0; n])?;
        let mut rng = rng_from_seed(seed, 0x1417);
        net.actor
            .init_orthogonal(&mut net.params, HIDDEN_GAIN, POLICY_HEAD_GAIN, &mut rng);
        net.critic
            .init_orthogonal(&mut net.params, HIDDEN_GAIN, VALUE_HEAD_GAIN, &mut rng);
        Ok(net)
    }

    /// A policy with the given parameters, laid out as [`ActorCritic::layout_for`] says.
    pub fn from_params(spec: PolicySpec, params: Vec<f32>) -> Result<Self, Error> {
        let layout = Self::layout_for(&spec)?;
        check_len("policy parameters", layout.len(), params.len())?;
        let actor = Mlp::new(spec.sizes(spec.act_dim), 0);
        let log_std_start = actor.num_params();
        let log_std = log_std_start..log_std_start + spec.act_dim;
        let critic = Mlp::new(spec.sizes(1), log_std.end);
        Ok(Self {
            spec,
            actor,
            critic,
            log_std,
            layout,
            params,
        })
    }

    /// The actor (first) and the critic (second), each with the range of the parameter vector
    /// it owns and addressing its parameters from the start of that range, so that the two
    /// networks can be run and updated apart (on two threads, say). The actor's range ends
    /// with the log-std ([`ActorCritic::log_std_range`]); the two ranges cover the vector.
    pub fn parts(&self) -> [(Mlp, Range<usize>); 2] {
        let boundary = self.log_std.end;
        [
            (self.actor.clone(), 0..boundary),
            (self.critic.rebased(boundary), boundary..self.params.len()),
        ]
    }

    /// The names, shapes and offsets of the tensors in the flat vector for `spec`.
    pub fn layout_for(spec: &PolicySpec) -> Result<ParamLayout, Error> {
        spec.validate()?;
        let mut layout = ParamLayout::default();
        Mlp::new(spec.sizes(spec.act_dim), 0).describe("actor", &mut layout);
        layout.push("actor.log_std".into(), vec![spec.act_dim]);
        Mlp::new(spec.sizes(1), 0).describe("critic", &mut layout);
        Ok(layout)
    }

    /// The structure.
    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    /// The tensors of the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// The flat parameter vector.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The flat parameter vector, for optimisers and loading.
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Where `actor.log_std` sits in the flat vector (and so in a gradient vector).
    pub fn log_std_range(&self) -> Range<usize> {
        self.log_std.clone()
    }

    /// The per-dimension log standard deviation.
    pub fn log_std(&self) -> &[f32] {
        &self.params[self.log_std.clone()]
    }

    /// Sets every log-std to `value` (e.g. a preset's `log_std_init`).
    pub fn fill_log_std(&mut self, value: f32) {
        let r = self.log_std.clone();
        self.params[r].fill(value);
    }

    fn rows(&self, obs: &[f32]) -> Result<usize, Error> {
        let d = self.spec.obs_dim;
        check_len(
            "observation batch (multiple of obs_dim)",
            obs.len().div_ceil(d) * d,
            obs.len(),
        )?;
        Ok(obs.len() / d)
    }

    /// Actor forward over a batch of observations (`rows × obs_dim`); read the means from
    /// [`PolicyCache::means`]. Returns the number of rows.
    pub fn forward_actor(&self, obs: &[f32], cache: &mut PolicyCache) -> Result<usize, Error> {
        let rows = self.rows(obs)?;
        self.actor
            .forward(&self.params, obs, rows, &mut cache.actor);
        Ok(rows)
    }

    /// Critic forward over a batch; read the values from [`PolicyCache::values`].
    pub fn forward_critic(&self, obs: &[f32], cache: &mut PolicyCache) -> Result<usize, Error> {
        let rows = self.rows(obs)?;
        self.critic
            .forward(&self.params, obs, rows, &mut cache.critic);
        Ok(rows)
    }

    /// Both forward passes (what a training step needs before [`ActorCritic::backward`]).
    pub fn forward(&self, obs: &[f32], cache: &mut PolicyCache) -> Result<usize, Error> {
        self.forward_actor(obs, cache)?;
        self.forward_critic(obs, cache)
    }

    /// Batched stochastic step for many envs at once: samples raw actions from the Gaussian,
    /// with their log-probabilities and the critic's values.
    pub fn act<R: rand::Rng + ?Sized>(
        &self,
        obs: &[f32],
        rng: &mut R,
        cache: &mut PolicyCache,
        out: &mut ActOutput,
    ) -> Result<(), Error> {
        let rows = self.forward(obs, cache)?;
        let a = self.spec.act_dim;
        out.actions.resize(rows * a, 0.0);
        out.log_probs.resize(rows, 0.0);
        gaussian::sample(cache.means(), self.log_std(), rng, &mut out.actions);
        gaussian::log_probs(
            cache.means(),
            self.log_std(),
            &out.actions,
            &mut out.log_probs,
        );
        out.values.clear();
        out.values.extend_from_slice(cache.values());
        Ok(())
    }

    /// Deterministic mode: writes the mean action of every row into `actions`.
    pub fn act_deterministic(
        &self,
        obs: &[f32],
        cache: &mut PolicyCache,
        actions: &mut Vec<f32>,
    ) -> Result<(), Error> {
        self.forward_actor(obs, cache)?;
        actions.clear();
        actions.extend_from_slice(cache.means());
        Ok(())
    }

    /// Backward through both networks for the forward pass in `cache` on `obs`: **adds**
    /// `∂L/∂params` into `grads` (same layout as the parameters) given `d_mean = ∂L/∂means`
    /// and `d_value = ∂L/∂values`. The log-std gradient is the caller's: add it at
    /// [`ActorCritic::log_std_range`].
    pub fn backward(
        &self,
        obs: &[f32],
        cache: &mut PolicyCache,
        d_mean: &[f32],
        d_value: &[f32],
        grads: &mut [f32],
    ) -> Result<(), Error> {
        let rows = cache.actor.batch();
        check_len("gradient vector", self.params.len(), grads.len())?;
        check_len("observation batch", rows * self.spec.obs_dim, obs.len())?;
        check_len("d_mean", rows * self.spec.act_dim, d_mean.len())?;
        check_len("d_value", rows, d_value.len())?;
        self.actor
            .backward(&self.params, obs, &mut cache.actor, d_mean, grads, None);
        self.critic
            .backward(&self.params, obs, &mut cache.critic, d_value, grads, None);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rng::rng_from_seed;

    fn spec() -> PolicySpec {
        PolicySpec::new(24, 4, vec![64, 64])
    }

    /// Row `r` of a batched forward pass compared bit for bit with the same row alone.
    fn rows_match_single_row_passes(rows: usize) -> bool {
        let net = ActorCritic::new(spec(), 3).expect("valid spec");
        let mut rng = rng_from_seed(4, 0);
        let mut obs = vec![0.0f32; rows * 24];
        crate::policy::rng::fill_standard_normal(&mut rng, &mut obs);
        let (mut batched, mut single) = (PolicyCache::default(), PolicyCache::default());
        net.forward(&obs, &mut batched).expect("shape");
        (0..rows).all(|r| {
            net.forward(&obs[r * 24..(r + 1) * 24], &mut single)
                .expect("shape");
            let same =
                |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
            same(&batched.means()[r * 4..(r + 1) * 4], single.means())
                && same(&batched.values()[r..r + 1], single.values())
        })
    }

    #[test]
    fn batched_rows_equal_single_rows_bit_for_bit() {
        // Every output of the backend's products is one fused multiply-add chain in a fixed
        // order whatever the batch (backend.rs), so a row's bits do not depend on the rows
        // beside it: reproducible mode acts on all its slots at once.
        for rows in [1, 2, 3, 5, 8, 16, 17, 37, 64, 100] {
            assert!(rows_match_single_row_passes(rows), "{rows} rows");
        }
    }

    #[test]
    fn layout_names_shapes_and_order() {
        let net = ActorCritic::new(spec(), 0).expect("valid spec");
        let names: Vec<_> = net
            .layout()
            .entries()
            .iter()
            .map(|e| e.name.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "actor.0.weight",
                "actor.0.bias",
                "actor.1.weight",
                "actor.1.bias",
                "actor.2.weight",
                "actor.2.bias",
                "actor.log_std",
                "critic.0.weight",
                "critic.0.bias",
                "critic.1.weight",
                "critic.1.bias",
                "critic.2.weight",
                "critic.2.bias",
            ]
        );
        assert_eq!(
            net.layout().get("actor.0.weight").map(|e| e.shape.clone()),
            Some(vec![64, 24])
        );
        assert_eq!(
            net.layout().get("critic.2.weight").map(|e| e.shape.clone()),
            Some(vec![1, 64])
        );
        let expected =
            (24 * 64 + 64 + 64 * 64 + 64 + 64 * 4 + 4) + 4 + (24 * 64 + 64 + 64 * 64 + 64 + 64 + 1);
        assert_eq!(net.num_params(), expected);
        assert_eq!(net.layout().len(), expected);
        assert_eq!(
            net.layout().get("actor.log_std").map(|e| e.range()),
            Some(net.log_std_range())
        );
    }

    #[test]
    fn init_is_seeded_with_zero_log_std_and_small_means() {
        let a = ActorCritic::new(spec(), 42).expect("valid spec");
        let b = ActorCritic::new(spec(), 42).expect("valid spec");
        let c = ActorCritic::new(spec(), 43).expect("valid spec");
        assert_eq!(a.params(), b.params());
        assert_ne!(a.params(), c.params());
        assert!(a.log_std().iter().all(|&v| v == 0.0));
        let head = a
            .layout()
            .get("actor.2.weight")
            .map(|e| e.range())
            .expect("head");
        let max_head = a.params()[head].iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(
            max_head <= 0.01 + 1e-6,
            "policy head gain 0.01, got max {max_head}"
        );
        let bias = a
            .layout()
            .get("critic.0.bias")
            .map(|e| e.range())
            .expect("bias");
        assert!(a.params()[bias].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn batched_forward_equals_row_by_row() {
        let net = ActorCritic::new(spec(), 1).expect("valid spec");
        let mut rng = rng_from_seed(9, 0);
        let rows = 37;
        let mut obs = vec![0.0; rows * 24];
        crate::policy::rng::fill_standard_normal(&mut rng, &mut obs);
        let mut cache = PolicyCache::default();
        net.forward(&obs, &mut cache).expect("shapes");
        let (means, values) = (cache.means().to_vec(), cache.values().to_vec());
        let mut one = PolicyCache::default();
        for r in 0..rows {
            net.forward(&obs[r * 24..(r + 1) * 24], &mut one)
                .expect("shapes");
            for j in 0..4 {
                assert!((one.means()[j] - means[r * 4 + j]).abs() < 1e-5);
            }
            assert!((one.values()[0] - values[r]).abs() < 1e-5);
        }
        assert!(net.forward(&obs[..25], &mut cache).is_err());
    }

    #[test]
    fn act_samples_around_the_mean_and_reports_log_probs() {
        let mut net = ActorCritic::new(spec(), 3).expect("valid spec");
        net.fill_log_std(-1.0);
        let obs = vec![0.5; 8 * 24];
        let mut cache = PolicyCache::default();
        let mut out = ActOutput::default();
        net.act(&obs, &mut rng_from_seed(4, 0), &mut cache, &mut out)
            .expect("shapes");
        assert_eq!(out.actions.len(), 32);
        let mut mean = Vec::new();
        net.act_deterministic(&obs, &mut cache, &mut mean)
            .expect("shapes");
        for r in 0..8 {
            let lp = gaussian::log_prob(
                &mean[r * 4..r * 4 + 4],
                net.log_std(),
                &out.actions[r * 4..r * 4 + 4],
            );
            assert!((lp - out.log_probs[r]).abs() < 1e-5);
        }
        // Same seed, same actions.
        let mut again = ActOutput::default();
        net.act(&obs, &mut rng_from_seed(4, 0), &mut cache, &mut again)
            .expect("shapes");
        assert_eq!(out, again);
    }

    #[test]
    fn from_params_rejects_wrong_length_and_bad_specs() {
        assert!(ActorCritic::from_params(spec(), vec![0.0; 10]).is_err());
        assert!(ActorCritic::new(PolicySpec::new(3, 2, vec![]), 0).is_err());
        assert!(ActorCritic::new(PolicySpec::new(3, 0, vec![4]), 0).is_err());
    }
}
