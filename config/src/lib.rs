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
