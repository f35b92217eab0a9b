//! stride's pure domain: no async runtime, no network, no clock.
//!
//! Layout:
//! - [`config`]: [`config::TrainConfig`], every hyperparameter of a run, from TOML, validated.
//! - [`env`]: BipedalWalker-v3 and its hardcore variant, stepped as Box2D 2.3 steps them, and
//!   the vectorised env.
//! - [`render`]: draws a scene snapshot (plain world-space data) into a 600 × 400 RGB frame.
//! - [`text`]: bitmap text (font8x8's 8 × 8 ASCII glyphs, integer scaling) on a tiny-skia pixmap.
//! - [`rollout`]: rollout fragments, the experience actors send the learner, and their checks.
//! - [`policy`]: the Gaussian actor-critic maths, Adam, normalisation and the policy bundle.
//! - [`error`]: [`Error`], the crate's one error type.

pub mod config;
pub mod env;
pub mod error;
pub mod policy;
pub mod render;
pub mod rollout;
pub mod text;

pub use error::Error;
