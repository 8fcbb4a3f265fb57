//! The actor: steps a batch of person-following environments, runs the perspective shift and the
//! Q-network locally (one batched inference per step), and sends experience to the learner over
//! Zenoh. [`core::ActorCore`] is the I/O-free part the learner's serial mode and evaluation reuse;
//! [`run`] is the process.

pub mod core;
pub mod inference;
pub mod model_set;
pub mod run;

pub use core::ActorCore;
pub use model_set::ModelSet;
