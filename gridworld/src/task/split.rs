//! Training and evaluation episodes from disjoint sets (SPEC §7, amended 2026-12-19).
//!
//! An episode is what its start fixes: the map (rivers and openings), the goal cell, the
//! follower's start pose and the leader's start pose; everything after follows from those and the
//! follower's actions (the leader is deterministic). [`episode_key`] hashes exactly that, and the
//! rule is: an episode belongs to the evaluation set when its key is 0 modulo [`EVAL_MODULUS`],
//! else to the training set. Training streams redraw every evaluation episode and evaluation
//! streams every training one, so no evaluation episode can occur in training, on any seed.

use crate::grid::Pose;

/// The evaluation streams' seed (the learner's default `learner.eval_seed`).
pub const EVAL_SEED: u64 = 1_000_000;

/// One episode in this many (by key) belongs to the evaluation set.
pub const EVAL_MODULUS: u64 = 4;

/// Which episodes a stream draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training episodes only (actors, phase 1's rollouts).
    Train,
    /// Evaluation episodes only (the learner's greedy evaluation, the ceiling).
    Eval,
    /// Every episode (the published generator as it is, for reference comparisons).
    Any,
}

impl Split {
    /// Whether an episode of key `key` belongs to this split.
    pub fn admits(self, key: u64) -> bool {
        let eval = key.is_multiple_of(EVAL_MODULUS);
        match self {
            Split::Train => !eval,
            Split::Eval => eval,
            Split::Any => true,
        }
    }
}

/// FNV-1a's offset basis: the start of every hash of [`fnv`].
pub(crate) const FNV_OFFSET: u64 = 0xcbf29ce484222325;

/// One FNV-1a step over the low 32 bits of `v` (the task's map, field-cache and episode keys).
pub(crate) fn fnv(h: u64, v: i32) -> u64 {
    (h ^ v as u32 as u64).wrapping_mul(0x100000001b3)
}

/// The episode's identity: FNV-1a over the map's description hash, the goal cell and both start
/// poses, then SplitMix64's finaliser so that every residue is equally likely.
pub fn episode_key(map: u64, goal: (i32, i32), follower: Pose, leader: Pose) -> u64 {
    let words = [
        map as u32 as i32,
        (map >> 32) as u32 as i32,
        goal.0,
        goal.1,
        follower.x,
        follower.y,
        follower.dir as i32,
        leader.x,
        leader.y,
        leader.dir as i32,
    ];
    let mut h = words.into_iter().fold(FNV_OFFSET, fnv);
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58476d1ce4e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d049bb133111eb);
    h ^ (h >> 31)
}
