//! stride's learner: receives rollouts, runs PPO updates and broadcasts new weights.
//!
//! The service lands with the distributed actor-learner work; for now the crate only fixes its
//! place in the workspace (it depends on `stride-common` and `stride-proto`, never on the actor).
