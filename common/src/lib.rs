//! stride's pure domain: no async runtime, no network, no clock.
//!
//! Layout:
//! - [`config`]: [`config::TrainConfig`], every hyperparameter of a run, from TOML, validated.
//! - [`env`]: the registered envs (BipedalWalker-v3, its hardcore variant,
//!   LunarLanderContinuous-v3), stepped as Box2D 2.3 steps them, and the vectorised env.
//! - [`rollout`]: rollout fragments, the experience actors send the learner, and their checks.
//! - [`sampler`]: the acting loop, env copies and a policy into fragments, used by the actor
//!   and the serial trainer alike.
//! - [`policy`]: the Gaussian actor-critic maths, Adam, normalisation and the policy bundle.
//! - [`error`]: [`Error`], the crate's one error type.

pub mod config;
pub mod env;
pub mod error;
pub mod policy;
pub mod rollout;
pub mod sampler;

pub use error::Error;
