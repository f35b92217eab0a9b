//! stride's actor: steps environment copies with the current policy and streams rollouts to the
//! learner.
//!
//! The service lands with the distributed actor-learner work; for now the crate only fixes its
//! place in the workspace (it depends on `stride-common` and `stride-proto`, never on the
//! learner).
