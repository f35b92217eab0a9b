//! Policy network maths: a Gaussian actor-critic over contiguous f32 buffers, its manual
//! backward pass, Adam, observation/reward normalisation and the shippable policy bundle.
//!
//! Layout:
//! - [`backend`]: matrix products and tanh over plain slices, the only numeric backend code.
//! - [`mlp`]: a tanh MLP in a slice of the flat parameter vector (forward, backward, init).
//! - [`actor_critic`]: [`ActorCritic`], separate actor and critic plus a learned log-std.
//! - [`gaussian`]: the diagonal Gaussian (sample, log-prob, entropy and their derivatives).
//! - [`layout`]: [`ParamLayout`], names and shapes of the tensors in the flat vector.
//! - [`adam`]: [`Adam`] over flat buffers.
//! - [`normalize`]: [`RunningMeanStd`] with exact merging and [`ObsNormalizer`] (the reward
//!   scaler built on them is the learner's `ppo::ReturnScaler`).
//! - [`bundle`]: [`PolicyBundle`], weights and statistics as versioned bytes.
//! - [`rng`]: the seeded [`PolicyRng`] streams and normal draws.

pub mod actor_critic;
pub mod adam;
pub mod backend;
pub mod bundle;
pub mod gaussian;
pub mod layout;
pub mod mlp;
pub mod normalize;
pub mod rng;

pub use actor_critic::{ActOutput, ActorCritic, MAX_STACK_OR_REPEAT, PolicyCache, PolicySpec};
pub use adam::{Adam, AdamSchedule, AdamStep};
pub use bundle::PolicyBundle;
pub use layout::{ParamEntry, ParamLayout};
pub use mlp::{Mlp, MlpCache};
pub use normalize::{ObsNormalizer, RunningMeanStd};
pub use rng::{PolicyRng, rng_from_seed};
