//! Gymnasium's BipedalWalker-v3 and BipedalWalkerHardcore-v3, stepped as Box2D 2.3 steps them
//! (docs/env-fidelity.md describes what is reproduced, how, and how closely).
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
//! - [`view`]: the renderer's snapshot of a walker (camera, colours).
//! - [`vec_env`]: [`VecEnv`], N copies with auto-reset and per-episode records.

pub mod constants;
pub mod lidar;
pub mod np_random;
mod physics;
pub mod reference;
pub mod scene;
pub mod terrain;
pub mod vec_env;
pub mod view;
pub mod walker;

pub use constants::{ACT_DIM, OBS_DIM};
pub use scene::PhysicsSettings;
pub use terrain::{FeatureKind, Obstacle, Terrain};
pub use vec_env::{EpisodeRecord, Outcome, SeedStream, VecEnv, VecStep};
pub use walker::{BipedalWalker, WalkerConfig, play_random};

/// One observation: 24 values (hull angle and speeds, joint angles and speeds, leg contacts,
/// 10 lidar fractions), scaled as in docs/env-fidelity.md §1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation(pub [f32; OBS_DIM]);

impl std::ops::Deref for Observation {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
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
    /// Starts a new episode whose terrain and initial push are determined by `seed`.
    fn reset(&mut self, seed: u64) -> Observation;
    /// Applies `action` for one step.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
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
