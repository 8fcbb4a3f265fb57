//! Configuration, readable by every crate without the weight of what it configures: the run
//! config ([`RunConfig`], one TOML file whose every key has a documented default), the models'
//! hyperparameters as plain data ([`models`]), the one `key=value` override parser
//! ([`overrides`]), the command-line flags every binary that loads a run config takes ([`cli`]),
//! and the widths every policy input follows. It links neither libtorch nor Zenoh: what names
//! model sizes is plain data, so no crate links the models just to read a run config.

pub mod cli;
pub mod models;
pub mod overrides;
pub mod run;

pub use models::{
    BridgeConfig, DqnConfig, PretrainSizes, TemperatureSchedule, WorldModelConfig, apex_epsilon,
};
pub use overrides::{OverrideError, apply_override, with_overrides};
pub use run::{ActorConfig, ConfigError, LearnerConfig, NetConfig, Protocol, RunConfig};

/// The seed of actor `actor`'s environment streams and action draws in a run seeded `run_seed`: a
/// SplitMix64 hash of the pair, so that no two (run, actor) pairs share a stream (with `seed + id`,
/// run s's actor 1 replayed run s+1's actor 0). Environment stream i of the actor is then
/// `(actor_seed, i)` (`gridworld::task::BatchEnv`).
pub fn actor_seed(run_seed: u64, actor: u32) -> u64 {
    fn splitmix64(x: u64) -> u64 {
        let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    splitmix64(splitmix64(run_seed) ^ u64::from(actor))
}

/// Columns of the leader's relative pose features (SPEC §5; `models::tensors::pose_features`).
pub const POSE_DIM: i64 = 8;

/// Width of the `models::policy::beliefs` part of a row for an (N, K) belief: 2·N·K.
pub fn belief_dim(n: usize, k: usize) -> usize {
    2 * n * k
}

/// Columns the pose ablation appends after the beliefs: [`POSE_DIM`] with `pose_features`, else 0.
pub fn pose_dim(pose_features: bool) -> usize {
    if pose_features { POSE_DIM as usize } else { 0 }
}

/// Width D of the `models::policy::dqn_input` row for an (N, K) belief (SPEC §5): 2·N·K, the paper's
/// [b_0 | b̂]; 2·N·K + 8 with the `pose_features` ablation. The one rule every input width
/// follows ([`crate::DqnConfig::input_dim_for`], the run config's check).
pub fn dqn_input_dim(n: usize, k: usize, pose_features: bool) -> usize {
    belief_dim(n, k) + pose_dim(pose_features)
}

#[cfg(test)]
mod tests {
    #[test]
    fn no_two_runs_or_actors_share_a_seed() {
        let mut seen = std::collections::HashSet::new();
        for run in 0..200u64 {
            for actor in 0..16u32 {
                assert!(seen.insert(super::actor_seed(run, actor)), "run {run} actor {actor} collides");
            }
        }
        assert_eq!(super::actor_seed(7, 3), super::actor_seed(7, 3), "a pure function of the pair");
    }
}
