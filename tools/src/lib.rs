//! stride's tools around a trained policy, apart from training itself:
//!
//! - [`eval`]: [`eval::evaluate_episodes`], episodes of a policy (mean action, a sample, or
//!   the random baseline) on any registered env, spread over threads, and [`eval::EvalReport`].
//! - [`plot`]: learning-curve PNGs of one or several run directories ([`plot::plot_runs`]).
//! - [`results`]: compact copies of runs kept in the repository ([`results::keep`]), the
//!   markdown tables of them ([`results::table`]), `train-summary.json`
//!   ([`results::summary`]) and the generated README blocks ([`results::readme`]).
//! - [`recording`]: [`recording::record_episode`], one walker episode of a policy drawn as an
//!   animated GIF ([`recording::write_gif`]) with the seed, step and return on every frame.
//! - [`export`]: [`export::export_safetensors`], the actor, log-std and observation
//!   normalisation as documented f32 tensors for use outside stride (e.g. numpy, PyTorch).
//! - [`render`]: draws a scene snapshot (plain world-space data) into a 600 × 400 RGB frame;
//!   [`view`] makes that snapshot of a walker (Gymnasium's camera and colours); [`text`]
//!   draws bitmap text (font8x8's 8 × 8 glyphs) on a frame.
//!
//! Errors are the learner's ([`stride_learner::Error`]), whose run directories and
//! checkpoints these tools read.

pub mod eval;
pub mod export;
pub mod plot;
pub mod recording;
pub mod render;
pub mod results;
pub mod text;
pub mod view;

pub use stride_learner::Error;
