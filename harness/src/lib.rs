//! The harness: the one crate that depends on both the actor and the learner, for what runs them
//! in one process. [`serial`] is serial mode (the `mbserial` binary), the deterministic
//! one-process twin of a distributed run; `mbbench` is the system benchmark.

pub mod serial;
