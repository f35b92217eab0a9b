//! stride's learner: receives rollouts, runs PPO updates and broadcasts new weights.
//!
//! Layout:
//! - [`ppo`]: [`ppo::BatchAssembler`] (fragments to batches: normalisation, reward scaling,
//!   values, GAE), the PPO loss and [`ppo::PpoLearner::update`]: the one training path that
//!   the service's update thread and the serial trainer both drive.
//! - [`trainer`]: [`trainer::SerialTrainer`], the sampler and the assembler in one process,
//!   and [`trainer::train_run`], a serial run in a run directory.
//! - [`seeds`]: the episode and sampling seeds the learner assigns (actors' ranges,
//!   reproducible rounds' slots).
//! - [`service`]: the gRPC learner service ([`service::run`], [`service::serve`],
//!   [`service::LearnerConfig`]): registration, weights broadcast, rollout upload and
//!   validation, batching on a dedicated update thread, status, auth, health and reflection.
//! - [`training_state`]: what a checkpoint holds of training ([`training_state::AssemblerState`],
//!   [`training_state::Books`]), shared by the service and `runs`.
//! - [`runs`]: run directories: [`runs::RunDir`] (config, metric CSVs, TensorBoard events,
//!   checkpoints), [`runs::Checkpoint`] (checksummed, atomic), resume, [`runs::load_policy`].
//! - [`tfevents`]: TensorBoard event files: [`tfevents::EventWriter`] of scalar summaries
//!   (TFRecord framing, masked CRC-32C, hand-encoded `Event` protobufs) and a checking reader.
//! - [`error`]: [`Error`], the crate's one error type.
//!
//! The crate depends on `stride-common` and `stride-proto`, never on the actor; evaluation,
//! plots, recordings and export live in `stride-tools`, which reads this crate's run
//! directories.

pub mod error;
pub mod ppo;
pub mod runs;
pub mod seeds;
pub mod service;
pub mod tfevents;
pub mod trainer;
pub mod training_state;

pub use error::Error;
