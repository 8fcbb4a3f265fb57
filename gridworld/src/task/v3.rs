//! Task v3's scripted followers (DECISIONS 119): the ceiling table's followers that show whether
//! the leader's mind matters. A v3 leader must *see* its escort, so a follower that trails
//! behind it (the v2 followers' rule) is not seen; these followers put themselves in front of
//! the leader, where it looks, with more or less information:
//! * [`scripted_memoryless`] acts on its current view only (no last-seen pose);
//! * [`scripted_front_pose`] is told the leader's true pose and stands in front of it;
//! * [`scripted_belief`] is told the leader's belief (the cell it believes the goal is on) and
//!   uses what it observes of the leader's pose: it stands in front of where the leader's plan
//!   to that cell takes it next;
//! * [`scripted_belief_pose`] is [`scripted_belief`] told the true pose as well.
//!
//! All of them use the map, as (a)–(c) do ([`super::ceiling`]); none steps on the goal.

use super::person_following::{
    PersonFollowing, free_off_goal, leader_ahead, scripted_blind, scripted_follower, towards_off_goal,
};
use crate::grid::{Pose, dir_vec};

/// Moves of the leader's plan the belief-told followers look ahead.
pub const LOOKAHEAD: usize = 2;

/// The memoryless follower: towards the leader while it sees it now, else (c)'s exploration.
pub fn scripted_memoryless(env: &mut PersonFollowing) -> u8 {
    if env.leader_estimate().visible { scripted_follower(env) } else { scripted_blind(env) }
}

/// Told the leader's true pose, no belief: in front of the leader as it stands now.
pub fn scripted_front_pose(env: &mut PersonFollowing) -> u8 {
    let l = env.leader();
    in_front_of(env, l)
}

/// Told the leader's belief, and its pose as observed (the last seen one): in front of where the
/// leader's plan to the cell it believes the goal is on takes it in [`LOOKAHEAD`] moves.
pub fn scripted_belief(env: &mut PersonFollowing) -> u8 {
    let Some(p) = env.last_seen_pose() else { return scripted_blind(env) };
    let q = leader_ahead(env, p, LOOKAHEAD);
    in_front_of(env, q)
}

/// [`scripted_belief`] told the leader's true pose as well.
pub fn scripted_belief_pose(env: &mut PersonFollowing) -> u8 {
    let q = leader_ahead(env, env.leader(), LOOKAHEAD);
    in_front_of(env, q)
}

/// Towards the first free cell (not the goal) one or two cells ahead of `p`, else beside it.
fn in_front_of(env: &mut PersonFollowing, p: Pose) -> u8 {
    let (dx, dy) = dir_vec(p.dir);
    let (rx, ry) = dir_vec((p.dir + 1) & 3);
    let spots = [(dx, dy), (2 * dx, 2 * dy), (rx, ry), (-rx, -ry), (0, 0)];
    let target = spots
        .into_iter()
        .map(|(ox, oy)| (p.x + ox, p.y + oy))
        .find(|&(x, y)| free_off_goal(env, x, y))
        .unwrap_or((p.x, p.y));
    towards_off_goal(env, target)
}
