//! The person-following task of SPEC §2: map generation, the leader and its waiting rule, the
//! reward in its documented order, the follower's observations, the local planner, and a batched
//! environment for actors.

mod batch;
mod config;
mod person_following;
pub mod plan;
#[cfg(test)]
mod tests;

pub use batch::{BatchEnv, BatchObs, write_observation};
pub use config::{ConfigError, PersonFollowingConfig, RewardConfig};
pub use person_following::{
    EndReason, LeaderEstimate, NUM_ACTIONS, PersonFollowing, TaskError, TaskStep, scripted_follower,
};
