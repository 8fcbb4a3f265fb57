//! Process plumbing shared by the `actor` and `learner` binaries: the run configuration, Zenoh
//! session set-up, the Prometheus endpoint, logging and shutdown signals. No learning math lives
//! here (that is `models`) and no message layout (that is `proto`).

pub mod cli;
pub mod config;
pub mod logging;
pub mod metrics;
pub mod net;
pub mod security;
pub mod shutdown;
pub mod status;

pub use config::{Protocol, RunConfig};
