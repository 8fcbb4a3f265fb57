//! The learner: replay with a rate limiter, world-model, bridge and DQN updates, versioned weight
//! broadcast, checkpoints, greedy evaluation, the run directory, and the local actors of the
//! embedded default. [`core::Learner`] is the I/O-free part and owns the schedule; [`run`] is the
//! distributed process (the one-process twin, serial mode, is the `harness` crate's: it drives
//! actors too). The policy it trains and evaluates is `models::policy`; this crate does not
//! depend on the actor. Its scalars also go to TensorBoard's event files ([`tensorboard`], through
//! the `tblog` crate).

pub mod checkpoint;
pub mod core;
pub mod delivery;
pub mod eval;
pub mod launch;
pub mod metrics;
pub mod phase1;
pub mod records;
pub mod replay;
pub mod replay_log;
pub mod run;
pub mod tensorboard;
pub mod trainer;
