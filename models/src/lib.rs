//! # models
//!
//! The learning core of mindbridge on tch (SPEC §3–§5): α-entmax, Gumbel-softmax, the discrete
//! world model (the influence-augmented local model as discrete VAEs), the exact Schrödinger bridge
//! (space-time Sinkhorn), the amortized bridge Φ_SB, the DQN over beliefs, the belief providers
//! and safetensors weight I/O, and the policy that turns observations into actions
//! ([`policy`]: belief features, greedy and ε-greedy choice, the Ape-X ε schedule), which the
//! actor, the learner's training and its evaluation all call. Pure learning math plus training
//! steps the learner calls: this crate never touches the network. It reads the observation record
//! of the `obs` crate and the model identities of `proto`.

pub mod belief;
pub mod bench;
pub mod bridge;
pub mod cache;
pub mod device;
pub mod diagnostics;
pub mod dqn;
pub mod entmax;
pub mod flat_mlp;
pub mod gumbel;
pub mod policy;
pub mod pretrain;
pub mod progress;
pub mod rollouts;
pub mod sinkhorn;
pub mod tensors;
pub mod weights;
pub mod world_model;

#[cfg(test)]
pub(crate) mod pyref;
