//! The sampler: env copies, a policy and per-column sampling streams turned into rollout
//! [`Fragment`]s. It is the one acting loop of stride: the actor's stepping thread drives it
//! with the policy versions it receives, and the serial trainer drives it with each version it
//! trains, so both produce their experience the same way.
//!
//! Layout:
//! - [`builder`]: [`FragmentBuilder`], env steps into valid, numbered fragments.

pub mod builder;

pub use builder::{FragmentBuilder, StepRecord};

use crate::Error;
use crate::env::{MakeEnv, PolicyEnv, SeedStream, VecEnv};
use crate::policy::{PolicyBundle, PolicyCache, PolicyRng, gaussian, rng_from_seed};
use crate::rollout::Fragment;

/// Which episodes and sampling streams a sampler uses, and the fragments it cuts: what a
/// learner assigns an actor at registration.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerSettings {
    /// The actor id stamped on every fragment.
    pub actor_id: u64,
    /// Env copies.
    pub num_envs: usize,
    /// Steps per copy in one fragment.
    pub fragment_steps: usize,
    /// First assigned episode seed; copy k's episode j uses `seed_start + j·num_envs + k`.
    pub seed_start: u64,
    /// Size of the assigned seed range.
    pub seed_count: u64,
    /// Seed of the action-sampling generators.
    pub sampling_seed: u64,
    /// Reproducible mode: the env slot of each column (else empty).
    pub slots: Vec<u32>,
    /// Reproducible mode: the run's number of slots; slot `s`'s episode `j` uses seed
    /// `seed_start + j·slot_count + s`. Unused otherwise.
    pub slot_count: u64,
}

/// Checks that a policy acts on an env of `obs_dim` observations and `act_dim` actions (its
/// input being `obs_stack` of those observations), and that its observation statistics (if
/// any) have the input's width.
pub fn check_policy(bundle: &PolicyBundle, obs_dim: usize, act_dim: usize) -> Result<(), Error> {
    let spec = bundle.policy.spec();
    if (spec.env_obs_dim(), spec.act_dim) != (obs_dim, act_dim)
        || spec.obs_dim != obs_dim * spec.obs_stack
    {
        return Err(Error::IncompatiblePolicy(format!(
            "policy maps {} observations ({} stacked) to {} actions, the env has {obs_dim} and \
             {act_dim}",
            spec.obs_dim, spec.obs_stack, spec.act_dim
        )));
    }
    if let Some(n) = &bundle.obs_norm
        && n.stats().dim() != spec.obs_dim
    {
        return Err(Error::IncompatiblePolicy(format!(
            "observation statistics have width {}, expected {}",
            n.stats().dim(),
            spec.obs_dim
        )));
    }
    Ok(())
}

/// The builder of the fragments a sampler with `settings` steps, for policy inputs of
/// `input_dim` values and `act_dim` actions.
fn fragment_builder(
    settings: &SamplerSettings,
    input_dim: usize,
    act_dim: usize,
) -> Result<FragmentBuilder, Error> {
    Ok(FragmentBuilder::new(
        settings.actor_id,
        settings.num_envs,
        settings.fragment_steps,
        input_dim,
        act_dim,
        settings.slots.clone(),
    )?)
}

/// Env copies with auto-reset, seen through the acting policy's observation stack and
/// stepped with its action repeat ([`PolicyEnv`]; the first policy acted with sets both, and
/// a later one must keep them), one sampling generator per column, and the fragment being
/// built. One fragment is acted by one policy version: [`Sampler::begin`] names it, then
/// [`Sampler::act`] and [`Sampler::step_env`] alternate until [`Sampler::is_full`], and
/// [`Sampler::finish`] hands the fragment out ([`Sampler::next_fragment`] does all of it).
pub struct Sampler {
    env: PolicyEnv,
    settings: SamplerSettings,
    builder: FragmentBuilder,
    rngs: Vec<PolicyRng>,
    cache: PolicyCache,
    seed_start: u64,
    seed_end: u128,
    /// Distance between consecutive episode seeds of one copy.
    seed_stride: u64,
    obs_dim: usize,
    act_dim: usize,
    means: Vec<f32>,
    obs: Vec<f32>,
    normalized: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    acted: bool,
    env_steps: u64,
}

impl Sampler {
    /// Makes the copies of `env` and resets them from the assigned seeds.
    pub fn new(env: impl MakeEnv, settings: SamplerSettings) -> Result<Self, Error> {
        let n = settings.num_envs;
        let seed_end = u128::from(settings.seed_start) + u128::from(settings.seed_count);
        let reproducible = !settings.slots.is_empty();
        // Reproducible mode: slot s's seeds are seed_start + j·slot_count + s.
        let streams: Vec<SeedStream> = if reproducible {
            let stride = settings.slot_count;
            if settings.slots.iter().any(|&s| u64::from(s) >= stride) {
                return Err(Error::BadSettings(format!(
                    "slots {:?} out of range for {stride} slots",
                    settings.slots
                )));
            }
            settings
                .slots
                .iter()
                .map(|&s| SeedStream {
                    first: settings.seed_start.wrapping_add(u64::from(s)),
                    stride,
                })
                .collect()
        } else {
            (0..n as u64)
                .map(|k| SeedStream {
                    first: settings.seed_start.wrapping_add(k),
                    stride: n as u64,
                })
                .collect()
        };
        // Every copy's first seed must lie in the range.
        let first_end = streams.iter().map(|s| u128::from(s.first) + 1).max();
        if first_end.unwrap_or(0) > seed_end {
            return Err(Error::SeedsExhausted {
                start: settings.seed_start,
                end: seed_end,
            });
        }
        let env = PolicyEnv::new(VecEnv::with_seeds(env, streams.clone()), 1, 1);
        let (obs_dim, act_dim) = (env.vec_env().obs_dim(), env.vec_env().act_dim());
        let builder = fragment_builder(&settings, obs_dim, act_dim)?;
        // One sampling stream per env column (per slot in reproducible mode), so an env's
        // actions do not depend on how many copies share the batch.
        let rngs = (0..n)
            .map(|k| {
                let stream = settings.slots.get(k).map_or(k as u64, |&s| u64::from(s));
                rng_from_seed(settings.sampling_seed, stream)
            })
            .collect();
        Ok(Self {
            seed_stride: streams.first().map_or(n as u64, |s| s.stride),
            env,
            builder,
            rngs,
            cache: PolicyCache::default(),
            seed_start: settings.seed_start,
            seed_end,
            obs_dim,
            act_dim,
            means: vec![0.0; n * act_dim],
            obs: vec![0.0; n * obs_dim],
            normalized: vec![0.0; n * obs_dim],
            actions: vec![0.0; n * act_dim],
            log_probs: vec![0.0; n],
            acted: false,
            env_steps: 0,
            settings,
        })
    }

    /// Sets the copies' training variation ([`crate::env::Env::set_variation`]) from their
    /// next episodes on; the episodes under way (at the start, the first ones, which are the
    /// registered env's) keep theirs.
    pub fn set_variation(&mut self, variation: &crate::env::Variation) {
        self.env.set_variation(variation);
    }

    /// Values per env observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Values per policy input: the observation stack's width.
    pub fn input_dim(&self) -> usize {
        self.env.input_dim()
    }

    /// Values per action.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Env copies.
    pub fn num_envs(&self) -> usize {
        self.rngs.len()
    }

    /// Current (stacked) observations of the copies (what the next step acts on).
    pub fn observations(&self) -> &[f32] {
        self.env.observations()
    }

    /// Takes on `bundle`'s observation stack and action repeat. Before the first env step
    /// they may change (the copies' stacks are refilled from their current, first
    /// observations and the fragment is restarted); after it a policy that differs is refused.
    fn adopt(&mut self, bundle: &PolicyBundle) -> Result<(), Error> {
        let spec = bundle.policy.spec();
        let (k, r) = (spec.obs_stack, spec.action_repeat);
        if (k, r) == (self.env.obs_stack(), self.env.action_repeat()) {
            return Ok(());
        }
        if self.env_steps > 0 {
            return Err(Error::IncompatiblePolicy(format!(
                "the policy stacks {k} observations and repeats actions {r} times, the \
                 sampler's episodes run with {} and {}",
                self.env.obs_stack(),
                self.env.action_repeat()
            )));
        }
        self.env.restack(k, r);
        let n = self.rngs.len();
        let d = self.env.input_dim();
        self.builder = fragment_builder(&self.settings, d, self.act_dim)?;
        self.builder.begin(bundle.version);
        self.obs = vec![0.0; n * d];
        self.normalized = vec![0.0; n * d];
        Ok(())
    }

    /// Env frames taken (summed over the copies), including those of discarded fragments.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Starts a fragment acted by `policy_version`, discarding any unfinished one.
    pub fn begin(&mut self, policy_version: u64) {
        self.builder.begin(policy_version);
        self.acted = false;
    }

    /// Whether the fragment has all its steps.
    pub fn is_full(&self) -> bool {
        self.builder.is_full()
    }

    /// Samples the next actions from `bundle` (checked by [`check_policy`]) on the current
    /// observations, normalised with the bundle's frozen statistics. Refuses a policy whose
    /// observation stack or action repeat differs from the one the sampler's episodes have
    /// been stepped with.
    pub fn act(&mut self, bundle: &PolicyBundle) -> Result<(), Error> {
        self.adopt(bundle)?;
        self.obs.copy_from_slice(self.env.observations());
        let input = match &bundle.obs_norm {
            Some(norm) => {
                norm.normalize(&self.obs, &mut self.normalized)?;
                &self.normalized
            }
            None => &self.obs,
        };
        // All rows at once: a row's outputs do not depend on the rows beside it (every
        // product is one fixed-order chain per output), so in reproducible mode a slot acts
        // alike whichever slots share this sampler.
        bundle.policy.forward_actor(input, &mut self.cache)?;
        self.means.copy_from_slice(self.cache.means());
        let log_std = bundle.policy.log_std();
        for ((rng, mean), out) in self
            .rngs
            .iter_mut()
            .zip(self.means.chunks_exact(self.act_dim))
            .zip(self.actions.chunks_exact_mut(self.act_dim))
        {
            gaussian::sample(mean, log_std, rng, out);
        }
        gaussian::log_probs(&self.means, log_std, &self.actions, &mut self.log_probs);
        self.acted = true;
        Ok(())
    }

    /// Steps every copy with the actions of the last [`Sampler::act`] and records the step
    /// in the fragment. Fails if a copy was reset with a seed past the assigned range.
    pub fn step_env(&mut self) -> Result<(), Error> {
        if !std::mem::take(&mut self.acted) {
            return Err(Error::BadSettings(
                "step_env without act: no actions were sampled for this step".into(),
            ));
        }
        let result = self.env.step(&self.actions)?;
        self.env_steps += result.frames;
        let stride = u128::from(self.seed_stride);
        if result
            .episodes
            .iter()
            .any(|r| u128::from(r.seed) + stride >= self.seed_end)
        {
            // The copy was just reset with the next seed, which lies outside the range.
            return Err(Error::SeedsExhausted {
                start: self.seed_start,
                end: self.seed_end,
            });
        }
        self.builder.push(StepRecord {
            observations: &self.obs,
            actions: &self.actions,
            log_probs: &self.log_probs,
            result: &result,
        })?;
        Ok(())
    }

    /// Completes the full fragment with the observations after its last step.
    pub fn finish(&mut self) -> Result<Fragment, Error> {
        Ok(self.builder.finish(self.env.observations())?)
    }

    /// Steps one whole fragment with `bundle`, stamped with the bundle's version.
    pub fn next_fragment(&mut self, bundle: &PolicyBundle) -> Result<Fragment, Error> {
        check_policy(bundle, self.obs_dim, self.act_dim)?;
        self.adopt(bundle)?;
        self.begin(bundle.version);
        while !self.is_full() {
            self.act(bundle)?;
            self.step_env()?;
        }
        self.finish()
    }
}
