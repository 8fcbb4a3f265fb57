//! The learner: replay with a rate limiter, world-model, bridge and DQN updates, versioned weight
//! broadcast, checkpoints, greedy evaluation, the run directory, and the local actors of the
//! embedded default. [`core::Learner`] is the I/O-free part; [`run`] is the distributed process and
//! [`serial`] the one-process twin.

pub mod checkpoint;
pub mod core;
pub mod eval;
pub mod launch;
pub mod metrics;
pub mod plot;
pub mod records;
pub mod replay;
pub mod run;
pub mod serial;
pub mod trainer;
