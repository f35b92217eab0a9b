//! stride's actor: steps environment copies with the learner's current policy and streams the
//! experience back as rollout fragments, following the learner across restarts.
//!
//! Layout:
//! - [`config`]: [`ActorConfig`], how to find and authenticate to the learner, validated.
//! - [`backoff`]: capped exponential backoff with seeded jitter between reconnections.
//! - [`stepper`]: [`Stepper`], the sampler (`stride_common::sampler`: env copies, the acting
//!   policy, fragments) on a dedicated thread, following the policy versions received.
//! - [`weights`]: the weight stream, reassembled and decoded into policy versions.
//! - `client`: the channel, the token interceptor, deadlines, registration replies.
//! - `session`: [`run`], the reconnect loop, and one registration's lifetime.
//! - [`error`]: [`ActorError`], the crate's one error type.
//!
//! Concurrency: [`run`] owns the async side (connection, the weight stream, the upload
//! stream, shutdown); physics and inference run on the stepping thread, which hands finished
//! fragments over a bounded channel and picks up new weights between fragments.

pub mod backoff;
mod client;
pub mod config;
pub mod error;
mod session;
pub mod stepper;
pub mod weights;

pub use backoff::BackoffConfig;
pub use config::ActorConfig;
pub use error::ActorError;
pub use session::{ActorExit, run};
pub use stepper::Stepper;
pub use tokio_util::sync::CancellationToken;
