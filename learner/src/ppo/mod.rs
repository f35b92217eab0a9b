//! Proximal policy optimisation for continuous control: rollouts, GAE, the clipped-surrogate
//! loss with its hand-written gradient, and the update loop.
//!
//! Layout:
//! - [`rollout`]: [`Rollout`] (time-major buffer) and [`Batch`] (flat training samples).
//! - [`gae`]: [`compute_gae`], termination versus truncation.
//! - [`loss`]: the minibatch loss and its gradient.
//! - [`update`]: [`PpoLearner::update`], one synchronous update returning [`UpdateStats`].

pub mod gae;
pub mod loss;
pub mod rollout;
pub mod update;

pub use gae::{GaeInputs, compute_gae};
pub use rollout::{Batch, Rollout, RolloutStep};
pub use update::{OptimizerState, PpoLearner, UpdateStats, explained_variance};
