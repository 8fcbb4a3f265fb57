//! The actor: steps a batch of person-following environments, runs the perspective shift and the
//! Q-network locally (one batched inference per step), and sends experience to the learner over
//! Zenoh. [`core::ActorCore`] is the I/O-free part (the harness's serial mode drives it too);
//! [`run`] is the process. What to do in a state is `models::policy`'s: the actor only schedules
//! and moves bytes.

pub mod core;
pub mod ledger;
pub mod model_set;
pub mod outbox;
pub mod run;

pub use core::ActorCore;
pub use model_set::ModelSet;
