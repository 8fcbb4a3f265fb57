//! The person-following task of SPEC §2: map generation, the leader and its waiting rule, the
//! reward in its documented order, the follower's observations, the local planner, and a batched
//! environment for actors.

mod batch;
pub mod ceiling;
mod config;
mod person_following;
#[cfg(test)]
mod pin_tests;
pub mod plan;
pub mod reactive;
pub mod split;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod v2_tests;
pub mod v3;
#[cfg(test)]
mod v3_tests;

pub use batch::{BatchEnv, BatchObs, write_observation};
pub use config::{ConfigError, Generator, PRESETS, PersonFollowingConfig, RewardConfig, Witness};
pub use person_following::{
    BELIEF_GOAL, JointState, LeaderEstimate, NUM_ACTIONS, PersonFollowing, Redraws, TaskError, TaskStep,
    scripted_blind, scripted_follower, scripted_reactive, scripted_true_pose,
};
pub use split::Split;
