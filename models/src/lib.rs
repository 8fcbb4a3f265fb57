//! # models
//!
//! The learning core of mindbridge on tch (SPEC §3–§5): α-entmax, Gumbel-softmax, the discrete
//! world model (the influence-augmented local model as discrete VAEs), the exact Schrödinger bridge
//! (space-time Sinkhorn), the amortized bridge Φ_SB, the DQN over beliefs, the belief providers
//! and safetensors weight I/O. Pure learning math plus training steps the learner calls: this
//! crate never touches the network.

pub mod belief;
pub mod bench;
pub mod bridge;
pub mod device;
pub mod dqn;
pub mod entmax;
pub mod fsio;
pub mod gumbel;
pub mod pretrain;
pub mod rollouts;
pub mod sinkhorn;
pub mod weights;
pub mod world_model;

#[cfg(test)]
pub(crate) mod pyref;
