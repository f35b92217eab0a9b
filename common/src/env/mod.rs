//! stride's environments: Gymnasium's BipedalWalker-v3, BipedalWalkerHardcore-v3 and
//! LunarLanderContinuous-v3, stepped as Box2D 2.3 steps them (docs/env-fidelity.md and
//! docs/lunar-lander.md describe what is reproduced, how, and how closely).
//!
//! Layout:
//! - [`constants`]: every constant of the original, in metres.
//! - [`np_random`]: NumPy's SeedSequence, PCG64 and Generator draws, so seeds are Gymnasium's.
//! - [`terrain`]: terrain and cloud generation (pure, seeded).
//! - `physics`: a rigid-body solver following Box2D 2.3's method (contacts, joints, time of
//!   impact).
//! - [`scene`]: the walker's world: terrain shapes, bodies, joints, motors, contact flags.
//! - [`reference`]: Gymnasium's recorded traces and their replay on stride's walker.
//! - [`lidar`]: the ten terrain-only rays, cast against the terrain geometry.
//! - [`walker`]: [`BipedalWalker`]: observation, reward, termination, time limit.
//! - [`vec_env`]: [`VecEnv`], N copies of any env with auto-reset and per-episode records.
//! - [`policy_env`]: [`ObsStack`] and [`PolicyEnv`]: copies as a policy with an observation
//!   stack and an action repeat sees and steps them.
//! - [`lander`]: [`LunarLander`], Gymnasium's LunarLanderContinuous-v3 on the same solver.
//! - [`registry`]: [`EnvId`] and [`EnvConfig`], the registered envs by Gymnasium id.
//! - [`variation`]: [`Variation`], what training changes about the episodes envs start
//!   (obstacle share, physics randomisation).

pub mod constants;
pub mod lander;
pub mod lidar;
pub mod np_random;
mod physics;
pub mod policy_env;
pub mod reference;
pub mod registry;
pub mod scene;
pub mod terrain;
pub mod variation;
pub mod vec_env;
pub mod walker;

pub use constants::{ACT_DIM, OBS_DIM};
pub use lander::{LanderConfig, LunarLander};
pub use policy_env::{ObsStack, PolicyEnv, PolicyStep};
pub use registry::{EnvConfig, EnvId, UnknownEnv};
pub use scene::PhysicsSettings;
pub use terrain::{FeatureKind, Obstacle, Terrain};
pub use variation::{PhysicsScales, Randomization, Variation};
pub use vec_env::{EnvCopies, EpisodeSummary, MakeEnv, Outcome, SeedStream, VecEnv, VecStep};
pub use walker::{BipedalWalker, WalkerConfig, play_random};

/// The widest observation of any registered env (the walker's 24 values).
pub const MAX_OBS_DIM: usize = 24;

/// One observation: up to [`MAX_OBS_DIM`] values, as many as the env observes (the walker's
/// 24 are scaled as in docs/env-fidelity.md §1, the lander's 8 as in docs/lunar-lander.md
/// §1). Reads as a slice.
#[derive(Clone, Copy)]
pub struct Observation {
    values: [f32; MAX_OBS_DIM],
    len: usize,
}

impl Observation {
    /// The observation of these values.
    ///
    /// # Panics
    /// If there are more than [`MAX_OBS_DIM`] of them.
    pub fn new(values: &[f32]) -> Observation {
        assert!(
            values.len() <= MAX_OBS_DIM,
            "{} observation values, at most {MAX_OBS_DIM}",
            values.len()
        );
        let mut obs = Observation {
            values: [0.0; MAX_OBS_DIM],
            len: values.len(),
        };
        obs.values[..values.len()].copy_from_slice(values);
        obs
    }
}

impl std::ops::Deref for Observation {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.values[..self.len]
    }
}

impl PartialEq for Observation {
    fn eq(&self, other: &Observation) -> bool {
        **self == **other
    }
}

impl std::fmt::Debug for Observation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Observation").field(&&**self).finish()
    }
}

/// The result of one env step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Observation after the step (the final observation if the episode ended).
    pub obs: Observation,
    /// Reward of the step.
    pub reward: f32,
    /// The episode ended by itself: a fall, leaving to the left, or reaching the finish line.
    pub terminated: bool,
    /// The episode hit the time limit (both flags can be set at once).
    pub truncated: bool,
}

/// Why a step was refused. A refused step leaves the env unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// The action does not have one value per joint.
    #[error("action has {got} values, expected {expected}")]
    WrongActionLength {
        /// Values given.
        got: usize,
        /// Values expected ([`ACT_DIM`] per env).
        expected: usize,
    },
    /// An action value is NaN or infinite.
    #[error("action value {index} is {value}, not a finite number")]
    NonFiniteAction {
        /// Position of the bad value in the action slice.
        index: usize,
        /// The bad value.
        value: f32,
    },
    /// The episode has ended; the env needs a reset before it can step again.
    #[error("the episode has ended; reset the env before stepping again")]
    EpisodeOver,
}

/// An episodic environment with continuous actions.
pub trait Env {
    /// Values per observation.
    fn obs_dim(&self) -> usize;
    /// Values per action.
    fn act_dim(&self) -> usize;
    /// Starts a new episode whose start (terrain, initial push or force) `seed` determines.
    fn reset(&mut self, seed: u64) -> Observation;
    /// Applies `action` for one step.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
    /// Steps taken in the current episode (the reset step not counted).
    fn steps(&self) -> u32;
    /// Whether the current episode has ended (a reset is needed before the next step).
    fn is_done(&self) -> bool;
    /// The x of the env's main body (the walker's hull, the lander), m.
    fn body_x(&self) -> f32;
    /// How the episode ended, read after its last step: a termination the env counts as
    /// reaching its goal is [`Outcome::Finished`], any other [`Outcome::Fell`], and an end
    /// without termination [`Outcome::TimeLimit`].
    fn outcome(&self) -> Outcome;
    /// Sets the training variation of the episodes reset from now on; every env starts with
    /// [`Variation::default`], the env as registered and the only one evaluation uses. Envs
    /// read what applies to them (the walker: its physics scales, and in Hardcore the share
    /// of obstacles) and ignore the rest.
    fn set_variation(&mut self, _variation: &Variation) {}
    /// Steps several copies once each with their slices of `actions`
    /// (`envs.len() × act_dim`); nothing moves unless every action is valid. Envs that can
    /// solve copies together (the walker's SIMD lanes) override this; the results are those
    /// of stepping each copy.
    fn step_copies(envs: &mut [Self], actions: &[f32]) -> Result<Vec<Step>, EnvError>
    where
        Self: Sized,
    {
        let Some(width) = envs.first().map(|e| e.act_dim()) else {
            return validate_action(actions, 0).map(|()| Vec::new());
        };
        validate_action(actions, envs.len() * width)?;
        if envs.iter().any(|e| e.is_done()) {
            return Err(EnvError::EpisodeOver);
        }
        envs.iter_mut()
            .zip(actions.chunks_exact(width))
            .map(|(env, action)| env.step(action))
            .collect()
    }
}

/// Checks that `action` holds `expected` finite values.
pub fn validate_action(action: &[f32], expected: usize) -> Result<(), EnvError> {
    if action.len() != expected {
        return Err(EnvError::WrongActionLength {
            got: action.len(),
            expected,
        });
    }
    match action.iter().position(|a| !a.is_finite()) {
        Some(index) => Err(EnvError::NonFiniteAction {
            index,
            value: action[index],
        }),
        None => Ok(()),
    }
}
