//! Proximal policy optimisation for continuous control: fragments assembled into batches,
//! GAE, the clipped-surrogate loss with its hand-written gradient, and the update loop. The
//! service's update thread and the serial trainer both train through [`BatchAssembler`].
//!
//! Layout:
//! - [`assembler`]: [`BatchAssembler`] (fragments to normalised, reward-scaled batches with
//!   values and advantages, and the update) and [`ReturnScaler`], the one reward scaler.
//! - [`batch`]: [`Batch`], flat training samples.
//! - [`gae`]: [`compute_gae`], termination versus truncation.
//! - [`loss`]: the minibatch loss and its gradient.
//! - [`update`]: [`PpoLearner::update`], one synchronous update returning [`UpdateStats`].

pub mod assembler;
pub mod batch;
pub mod gae;
pub mod loss;
pub mod update;

pub use assembler::{BatchAssembler, ReturnScaler, Verdict};
pub use batch::Batch;
pub use gae::{GaeInputs, compute_gae};
pub use update::{OptimizerState, PpoLearner, UpdateStats, explained_variance};
