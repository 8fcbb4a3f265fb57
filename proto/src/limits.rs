//! Bounds a receiver applies to untrusted messages.

/// Bounds a receiver applies to untrusted messages. The defaults leave ample room for real runs
/// (a 16 × 16-step batch with 5 × 5 views is about 52 KB) while refusing anything absurd.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Largest encoded experience batch, actor report or control message, in bytes.
    pub max_message_bytes: usize,
    /// Largest encoded weights message, in bytes (values above [`crate::codec::MAX_SEQUENCE_BYTES`] do not help:
    /// the safetensors vector itself is capped there).
    pub max_weights_bytes: usize,
    /// Most environment streams one actor may run (E).
    pub max_envs: u16,
    /// Most steps in one experience batch (T).
    pub max_steps: u16,
    /// Longest local plan (H).
    pub max_horizon: u8,
    /// Largest view side (vs).
    pub max_view: u8,
    /// Largest grid coordinate a pose may hold.
    pub max_grid: i32,
    /// Largest |reward| of one step.
    pub max_abs_reward: f32,
    /// Longest free-form label (the weights' architecture hash), in bytes.
    pub max_string: usize,
    /// Most finished-episode summaries in one stats report.
    pub max_finished: usize,
    /// Widest belief row an observation may carry (2·N·K; 128 at the defaults).
    pub max_belief_dim: u16,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            max_message_bytes: 16 << 20,
            max_weights_bytes: 64 << 20,
            max_envs: 1024,
            max_steps: 1024,
            max_horizon: 32,
            max_view: 15,
            max_grid: 64,
            max_abs_reward: 1e4,
            max_string: 128,
            max_finished: 4096,
            max_belief_dim: 4096,
        }
    }
}
