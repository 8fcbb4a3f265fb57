//! Unit tests of the person-following task (SPEC §2) on situations built by hand: each reward
//! term, the step order, the leader's waiting rule and shortest pose plan, the lost/unescorted/
//! max-steps endings, the map generator's (2,2) fix, the follower's observations and odometry,
//! the local planner, and the batched environment's determinism and next-step auto-reset.
//!
//! Expected values are derived here from SPEC §1–§2, not read back from the implementation: the
//! pose searches, view transforms and dead reckoning below are written independently.

use std::collections::{HashMap, HashSet, VecDeque};

use obs::flags;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::plan::{FORWARD, LEFT, RIGHT, STAY};
use obs::End;

use super::{
    BatchEnv, BatchObs, PersonFollowing, PersonFollowingConfig, TaskError, TaskStep, scripted_follower,
    scripted_reactive,
};
use crate::grid::{Grid, Pose};
use crate::layout::Layout;
use crate::object::{DOOR_OPEN, Kind, Object};
use crate::view::{ViewScratch, gen_view};

// ---------------------------------------------------------------------------------------------
// Maps and helpers
// ---------------------------------------------------------------------------------------------

/// Open 9×9 room, goal at (7,7).
const OPEN: &str = "\
#########
#.......#
#.......#
#.......#
#.......#
#.......#
#.......#
#......G#
#########
";

/// Open 9×9 room, goal at (7,1): a leader on row 1 facing right walks straight to it.
const ROW1_EAST: &str = "\
#########
#......G#
#.......#
#.......#
#.......#
#.......#
#.......#
#.......#
#########
";

/// Open 9×9 room, goal at (1,1): a leader on row 1 facing left walks straight to it.
const ROW1_WEST: &str = "\
#########
#G......#
#.......#
#.......#
#.......#
#.......#
#.......#
#.......#
#########
";

/// A maze where orientation matters: dead ends, a corridor and turns.
const MAZE: &str = "\
#########
#...#...#
#.#.#.#.#
#.#...#.#
#.#####.#
#.......#
#.#####.#
#......G#
#########
";

/// A room with a small wall block in the middle, for occlusion and detours.
const BLOCK: &str = "\
#########
#.......#
#.......#
#..##...#
#...#...#
#.......#
#.......#
#......G#
#########
";

/// A wall row across the middle (open at both ends), for occlusion.
const WALL_ROW: &str = "\
#########
#.......#
#.......#
#.#####.#
#.......#
#.......#
#.......#
#......G#
#########
";

const DIRS: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

fn pose(x: i32, y: i32, dir: u8) -> Pose {
    Pose::new(x, y, dir)
}

fn grid_of(text: &str) -> Grid {
    Layout::parse(text).expect("test layout parses").grid
}

fn goal_of(grid: &Grid) -> (i32, i32) {
    for y in 0..grid.height() as i32 {
        for x in 0..grid.width() as i32 {
            if grid.get(x, y).map(|o| o.kind) == Some(Kind::Goal) {
                return (x, y);
            }
        }
    }
    panic!("test layout has no goal")
}

/// A task on `text` with the given poses; the goal is the layout's `G`.
fn task(cfg: PersonFollowingConfig, text: &str, follower: Pose, leader: Pose) -> PersonFollowing {
    let grid = grid_of(text);
    let goal = goal_of(&grid);
    let mut env = PersonFollowing::new(cfg, 0, 0).expect("valid config");
    env.reset_custom(&grid, follower, leader, goal).expect("valid custom start");
    env
}

fn default_task(text: &str, follower: Pose, leader: Pose) -> PersonFollowing {
    task(PersonFollowingConfig::default(), text, follower, leader)
}

/// A config where the episode only ends at the leader's goal or `max_steps`.
fn never_lost() -> PersonFollowingConfig {
    PersonFollowingConfig { lost_limit: 10_000, max_steps: 1_000, ..PersonFollowingConfig::default() }
}

/// Whether an agent of the task may stand on the cell (our maps hold only walls and the goal).
fn walkable(grid: &Grid, x: i32, y: i32) -> bool {
    grid.contains(x, y) && grid.get(x, y).is_none_or(|o| o.kind == Kind::Goal)
}

fn turn_left(p: Pose) -> Pose {
    pose(p.x, p.y, (p.dir + 3) % 4)
}

fn turn_right(p: Pose) -> Pose {
    pose(p.x, p.y, (p.dir + 1) % 4)
}

fn ahead(p: Pose) -> Pose {
    let (dx, dy) = DIRS[p.dir as usize];
    pose(p.x + dx, p.y + dy, p.dir)
}

/// Breadth-first search over (x, y, dir) with unit-cost left/right/forward; the number of
/// actions from `from` to the first pose accepted by `done`.
fn pose_bfs(walk: impl Fn(i32, i32) -> bool, from: Pose, done: impl Fn(Pose) -> bool) -> Option<usize> {
    let mut dist = HashMap::from([(from, 0usize)]);
    let mut queue = VecDeque::from([from]);
    while let Some(p) = queue.pop_front() {
        let d = dist[&p];
        if done(p) {
            return Some(d);
        }
        let f = ahead(p);
        let mut next = vec![turn_left(p), turn_right(p)];
        if walk(f.x, f.y) {
            next.push(f);
        }
        for q in next {
            if let std::collections::hash_map::Entry::Vacant(e) = dist.entry(q) {
                e.insert(d + 1);
                queue.push_back(q);
            }
        }
    }
    None
}

/// Shortest pose-plan length from `from` to cell `cell` on `grid`.
fn world_dist(grid: &Grid, from: Pose, cell: (i32, i32)) -> usize {
    pose_bfs(|x, y| walkable(grid, x, y), from, |p| (p.x, p.y) == cell).expect("reachable")
}

/// (ahead, right) offsets of world cell (x, y) from `p`.
fn offsets(p: Pose, x: i32, y: i32) -> (i32, i32) {
    let (dx, dy) = DIRS[p.dir as usize];
    let (rx, ry) = (-dy, dx);
    let (lx, ly) = (x - p.x, y - p.y);
    (dx * lx + dy * ly, rx * lx + ry * ly)
}

/// View cell of (ahead, right) offsets: the agent sits at (vs/2, vs − 1) facing view-up.
fn view_cell(vs: usize, (f, r): (i32, i32)) -> (i32, i32) {
    (r + vs as i32 / 2, vs as i32 - 1 - f)
}

/// Whether world cell (x, y) lies in the `vs × vs` window of an agent at `p` (see-through).
fn in_window(p: Pose, vs: usize, x: i32, y: i32) -> bool {
    let (vx, vy) = view_cell(vs, offsets(p, x, y));
    (0..vs as i32).contains(&vx) && (0..vs as i32).contains(&vy)
}

/// A fresh `gen_view` of `grid` from `at`.
fn view_of(grid: &Grid, at: Pose, vs: usize, see_through: bool) -> Vec<u8> {
    let mut scratch = ViewScratch::new(vs);
    let mut img = vec![0u8; vs * vs * 3];
    gen_view(grid, at, see_through, None, &mut scratch, &mut img);
    img
}

fn pixel(img: &[u8], vs: usize, vx: i32, vy: i32) -> [u8; 3] {
    let i = (vx as usize * vs + vy as usize) * 3;
    [img[i], img[i + 1], img[i + 2]]
}

fn step(env: &mut PersonFollowing, a: u8) -> TaskStep {
    env.step(a).expect("valid action")
}

fn running(s: &TaskStep) -> bool {
    !s.terminated && !s.truncated && s.end == End::Running
}

// ---------------------------------------------------------------------------------------------
// 1. Reward terms, each computed by hand
// ---------------------------------------------------------------------------------------------

#[test]
fn reward_proximity_bonus_alone_when_close_but_unseen() {
    // Leader on the goal right behind the follower: d = 3 (turn, turn, forward), not in view,
    // and a leader on the goal never moves.
    let mut env = default_task(OPEN, pose(6, 7, 2), pose(7, 7, 0));
    let s = step(&mut env, STAY);
    assert_eq!(s.distance, 3);
    assert!(!env.leader_estimate().visible);
    assert_eq!(s.reward, 0.0 + 1.5 / (1.0 + 3.0));
    assert!(running(&s), "close and unseen on the goal is no escort: {s:?}");
    assert_eq!(env.lost_counter(), 0);
}

#[test]
fn reward_seen_bonus_is_added_when_close() {
    // Leader two cells ahead, in view, walking straight to the goal (7,1): it moves to (5,1), so
    // d = 3 after both acted, like the unseen case above but with +0.5 for seeing it.
    let mut env = default_task(ROW1_EAST, pose(2, 1, 0), pose(4, 1, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(5, 1, 0));
    assert_eq!(s.distance, 3);
    assert!(env.leader_estimate().visible);
    assert_eq!(s.reward, 0.0 + 1.5 / (1.0 + 3.0) + 0.5);
    assert!(running(&s));
}

#[test]
fn reward_proximity_bonus_at_distances_one_and_two() {
    // d = 1: the leader faces up and must turn right first, so it stays in the cell ahead.
    let mut env = default_task(ROW1_EAST, pose(3, 1, 0), pose(4, 1, 3));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(4, 1, 0));
    assert_eq!(s.distance, 1);
    assert_eq!(s.reward, 0.0 + 1.5 / (1.0 + 1.0) + 0.5);
    // d = 2: the leader steps from the cell ahead to the next one.
    let mut env = default_task(ROW1_EAST, pose(3, 1, 0), pose(4, 1, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(5, 1, 0));
    assert_eq!(s.distance, 2);
    assert_eq!(s.reward, 0.0 + 1.5 / (1.0 + 2.0) + 0.5);
}

#[test]
fn reward_share_penalty_when_the_leader_walks_into_the_follower() {
    // The follower at (5,1) faces the leader at (4,1), which walks on to the goal (7,1) and so
    // into the follower's cell. No bump (the follower stayed); d = 0 gives no proximity bonus.
    let mut env = default_task(ROW1_EAST, pose(5, 1, 2), pose(4, 1, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(5, 1, 0));
    assert_eq!(s.distance, 0);
    assert_eq!(s.reward, 0.0 - 0.01 + 0.5);
    assert!(running(&s));
}

#[test]
fn reward_bump_and_share_together() {
    // The follower moves into the leader's cell; the leader only turns (right, towards (7,1)),
    // so they also share the cell after both acted.
    let mut env = default_task(ROW1_EAST, pose(3, 1, 0), pose(4, 1, 3));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(4, 1, 0));
    assert_eq!(env.leader(), pose(4, 1, 0));
    assert_eq!(s.distance, 0);
    assert_eq!(s.reward, 0.0 - 0.01 - 0.01 + 0.5);
}

#[test]
fn reward_far_penalty_is_005_per_plan_step() {
    // From (1,1) facing right to (5,5): 4 forward, 1 turn, 4 forward = 9. Not in view, so the
    // leader waits and the distance stays 9.
    let mut env = default_task(OPEN, pose(1, 1, 0), pose(5, 5, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(5, 5, 0));
    assert_eq!(s.distance, 9);
    assert_eq!(s.reward, 0.0 - 0.05 * 9.0);
    assert!(running(&s));
    assert_eq!(env.lost_counter(), 1);
}

#[test]
fn reward_escort_bonus_terminates() {
    // The leader at (6,7) sees-and-close moves onto the goal (7,7); the follower at (4,7) facing
    // right still sees it, d = 3.
    let mut env = default_task(OPEN, pose(4, 7, 0), pose(6, 7, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(7, 7, 0));
    assert_eq!(s.distance, 3);
    assert_eq!(s.reward, 0.0 + 1.5 / (1.0 + 3.0) + 0.5 + 100.0);
    assert!(s.terminated && !s.truncated);
    assert_eq!(s.end, End::Escorted);
    assert_eq!(env.episode_return(), s.reward);
}

#[test]
fn follower_on_goal_terminates_with_minigrid_reward() {
    // One step: forward onto the goal at step 1. The leader at (1,1) is out of view and waits;
    // from (7,7) facing right to (1,1): turn left, 6 forward, turn left, 6 forward = 14.
    let mut env = default_task(OPEN, pose(6, 7, 0), pose(1, 1, 0));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(7, 7, 0));
    assert_eq!(s.distance, 14);
    assert_eq!(s.reward, (1.0 - 0.9 * (1.0 / 200.0)) - 0.05 * 14.0);
    assert!(s.terminated && !s.truncated);
    assert_eq!(s.end, End::FollowerGoal);

    // Three steps (max_steps 10): the MiniGrid reward uses step_count = 3.
    let cfg = PersonFollowingConfig { max_steps: 10, ..never_lost() };
    let mut env = task(cfg, OPEN, pose(7, 4, 1), pose(1, 1, 0));
    for _ in 0..2 {
        assert!(running(&step(&mut env, FORWARD)));
    }
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(7, 7, 1));
    let d = world_dist(env.grid(), env.follower(), (env.leader().x, env.leader().y));
    assert_eq!(s.distance as usize, d);
    assert_eq!(s.reward, (1.0 - 0.9 * (3.0 / 10.0)) - 0.05 * d as f64);
    assert!(s.terminated);
    assert_eq!(s.end, End::FollowerGoal);
}

#[test]
fn follower_on_goal_keeps_its_end_reason_when_lost_in_the_same_step() {
    // The follower walks three far steps onto the goal: the third step both terminates (goal)
    // and reaches the lost limit. The termination is what the step reports as its reason.
    let mut env = default_task(OPEN, pose(7, 4, 1), pose(1, 1, 0));
    assert!(running(&step(&mut env, FORWARD)));
    assert!(running(&step(&mut env, FORWARD)));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.lost_counter(), 3);
    assert!(s.terminated && s.truncated);
    assert_eq!(s.end, End::FollowerGoal);
}

// ---------------------------------------------------------------------------------------------
// 2. Step order
// ---------------------------------------------------------------------------------------------

#[test]
fn reward_uses_the_distance_after_the_leader_moved() {
    // Before the leader moves d = 2 (bonus 1.5/3); after it moves d = 3 (bonus 1.5/4).
    let mut env = default_task(ROW1_EAST, pose(2, 1, 0), pose(4, 1, 0));
    assert_eq!(env.last_step().distance, 2);
    let s = step(&mut env, STAY);
    assert_eq!(s.distance, 3);
    assert_eq!(s.reward, 0.0 + 1.5 / 4.0 + 0.5);
    assert_ne!(s.reward, 0.0 + 1.5 / 3.0 + 0.5);
}

#[test]
fn bump_uses_the_leader_cell_before_the_leader_moves() {
    // The follower steps into (4,1) where the leader stands; the leader then walks on to (5,1).
    let mut env = default_task(ROW1_EAST, pose(3, 1, 0), pose(4, 1, 0));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(4, 1, 0));
    assert_eq!(env.leader(), pose(5, 1, 0));
    assert_eq!(s.distance, 1);
    assert_eq!(s.reward, 0.0 - 0.01 + 1.5 / 2.0 + 0.5);

    // The follower steps into (4,1) and the leader (at (4,2), facing up) then walks into it:
    // a shared cell, but no bump, since the leader was elsewhere when the follower moved.
    let mut env = default_task(ROW1_EAST, pose(3, 1, 0), pose(4, 2, 3));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(4, 1, 0));
    assert_eq!(env.leader(), pose(4, 1, 3));
    assert_eq!(s.reward, 0.0 - 0.01 + 0.5);
}

#[test]
fn a_blocked_forward_into_nothing_is_no_bump() {
    // Facing the wall with the leader sharing the cell: forward is blocked, so no bump, only the
    // shared-cell penalty (the leader turns towards the goal and stays).
    let mut env = default_task(ROW1_EAST, pose(7, 2, 0), pose(7, 2, 2));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.follower(), pose(7, 2, 0));
    assert_eq!((env.leader().x, env.leader().y), (7, 2));
    assert_eq!(s.reward, 0.0 - 0.01 + 0.5);
}

#[test]
fn the_follower_acts_before_the_leader() {
    // The leader stands right behind the follower (unseen). The follower turns right and so
    // sees it at d = 2 (right, forward): the leader, deciding after the follower, moves at once.
    let mut env = default_task(ROW1_EAST, pose(3, 1, 2), pose(4, 1, 0));
    assert!(!env.leader_estimate().visible);
    let s = step(&mut env, RIGHT);
    assert_eq!(env.follower(), pose(3, 1, 3));
    assert_eq!(env.leader(), pose(5, 1, 0), "the leader waited as if the follower had not turned");
    assert_eq!(s.distance, 3);
}

// ---------------------------------------------------------------------------------------------
// 3. The leader's waiting rule
// ---------------------------------------------------------------------------------------------

#[test]
fn leader_moves_every_step_while_seen_and_close_and_waits_at_most_two_otherwise() {
    // The follower stays at (1,1) facing right (window x 1..=5). The leader walks right to the
    // goal (7,1): close and seen for three steps, then far (seen at x = 5, unseen beyond).
    let mut env = task(never_lost(), ROW1_EAST, pose(1, 1, 0), pose(2, 1, 0));
    let want_x = [3, 4, 5, 5, 5, 6, 6, 6, 7];
    for (k, &x) in want_x.iter().enumerate() {
        let s = step(&mut env, STAY);
        assert_eq!(env.leader(), pose(x, 1, 0), "after step {}", k + 1);
        if k < 8 {
            assert!(running(&s), "step {}: {s:?}", k + 1);
        } else {
            assert!(s.truncated && !s.terminated);
            assert_eq!(s.end, End::Unescorted);
        }
    }
}

#[test]
fn leader_waits_while_unseen_even_when_close() {
    // Right behind the follower: d = 3 but unseen. Waits twice, moves on the third step, along
    // its shortest plan to (7,7): forward to (6,4).
    let mut env = task(never_lost(), OPEN, pose(4, 4, 2), pose(5, 4, 0));
    assert_eq!(env.last_step().distance, 3);
    for _ in 0..2 {
        let s = step(&mut env, STAY);
        assert_eq!(env.leader(), pose(5, 4, 0));
        assert_eq!(s.distance, 3);
    }
    step(&mut env, STAY);
    assert_eq!(env.leader(), pose(6, 4, 0));
    // and the count restarts: two more waits, then a move
    step(&mut env, STAY);
    step(&mut env, STAY);
    assert_eq!(env.leader(), pose(6, 4, 0));
    step(&mut env, STAY);
    assert_ne!(env.leader(), pose(6, 4, 0));
}

#[test]
fn leader_waits_while_seen_but_far() {
    // Seen (x = 5 in the window of (1,4) facing right) but d = 4.
    let mut env = task(never_lost(), OPEN, pose(1, 4, 0), pose(5, 4, 0));
    assert!(env.leader_estimate().visible);
    assert_eq!(env.last_step().distance, 4);
    step(&mut env, STAY);
    step(&mut env, STAY);
    assert_eq!(env.leader(), pose(5, 4, 0));
    step(&mut env, STAY);
    assert_ne!(env.leader(), pose(5, 4, 0));
}

#[test]
fn leader_never_moves_once_at_the_goal() {
    // Close but unseen (right behind the follower): the third-step move never comes.
    let mut env = default_task(OPEN, pose(6, 7, 2), pose(7, 7, 0));
    for _ in 0..7 {
        assert!(running(&step(&mut env, STAY)));
        assert_eq!(env.leader(), pose(7, 7, 0));
    }
}

// ---------------------------------------------------------------------------------------------
// 4. Endings: lost, unescorted, max steps
// ---------------------------------------------------------------------------------------------

#[test]
fn lost_after_exactly_three_far_steps_and_a_close_step_resets_the_counter() {
    // The leader walks left along row 1 to the goal (1,1); the follower at (4,1) faces down.
    let mut env = default_task(ROW1_WEST, pose(4, 1, 1), pose(7, 1, 2));
    // Unseen (x = 7 outside 2..=6), d = 4 (turn left, 3 forward): two far waits.
    let s = step(&mut env, STAY);
    assert_eq!((s.distance, env.lost_counter(), env.leader()), (4, 1, pose(7, 1, 2)));
    assert_eq!(s.reward, 0.0 - 0.05 * 4.0);
    let s = step(&mut env, STAY);
    assert_eq!((s.distance, env.lost_counter(), env.leader()), (4, 2, pose(7, 1, 2)));
    assert!(running(&s));
    // The leader moves on its third step, into view at d = 3: a close step resets the counter.
    let s = step(&mut env, STAY);
    assert_eq!((s.distance, env.lost_counter(), env.leader()), (3, 0, pose(6, 1, 2)));
    assert!(running(&s));
    // Seen and close: it moves on, d = 2.
    let s = step(&mut env, STAY);
    assert_eq!((s.distance, env.lost_counter(), env.leader()), (2, 0, pose(5, 1, 2)));
    // The follower walks down, out of sight and far: 1, 2, and lost at the third.
    let s = step(&mut env, FORWARD);
    assert_eq!((s.distance, env.lost_counter()), (4, 1));
    assert!(running(&s));
    let s = step(&mut env, FORWARD);
    assert_eq!((s.distance, env.lost_counter()), (5, 2));
    assert!(running(&s));
    let s = step(&mut env, FORWARD);
    assert_eq!(env.leader(), pose(4, 1, 2), "the leader moved on its third wait");
    assert_eq!((s.distance, env.lost_counter()), (5, 3));
    assert!(s.truncated && !s.terminated);
    assert_eq!(s.end, End::Lost);
    assert_eq!(s.reward, 0.0 - 0.05 * 5.0);
}

#[test]
fn leader_reaching_the_goal_while_far_is_unescorted() {
    // Seen and d = 3: the leader steps onto the goal, which makes d = 4.
    let mut env = default_task(OPEN, pose(3, 7, 0), pose(6, 7, 0));
    let s = step(&mut env, STAY);
    assert_eq!(env.leader(), pose(7, 7, 0));
    assert_eq!(s.distance, 4);
    assert_eq!(env.lost_counter(), 1);
    assert!(s.truncated && !s.terminated);
    assert_eq!(s.end, End::Unescorted);
    assert_eq!(s.reward, 0.0 - 0.05 * 4.0);
}

#[test]
fn max_steps_truncates() {
    let cfg = PersonFollowingConfig { max_steps: 2, ..PersonFollowingConfig::default() };
    let mut env = task(cfg, ROW1_EAST, pose(1, 1, 0), pose(2, 1, 0));
    let s = step(&mut env, STAY);
    assert!(running(&s));
    let s = step(&mut env, STAY);
    assert_eq!(s.distance, 3, "close, so no other ending applies");
    assert!(s.truncated && !s.terminated);
    assert_eq!(s.end, End::MaxSteps);
    assert_eq!(env.step_count(), 2);

    // An escort on the last step is a termination and keeps its reason.
    let cfg = PersonFollowingConfig { max_steps: 1, ..PersonFollowingConfig::default() };
    let mut env = task(cfg, OPEN, pose(4, 7, 0), pose(6, 7, 0));
    let s = step(&mut env, STAY);
    assert!(s.terminated && s.truncated);
    assert_eq!(s.end, End::Escorted);
}

// ---------------------------------------------------------------------------------------------
// 5. Map generation and the (2,2) fix
// ---------------------------------------------------------------------------------------------

/// First free interior cell in breadth-first order right, down, left, up from (2,2), skipping
/// the follower's (1,1).
fn bfs_free_cell(grid: &Grid) -> (i32, i32) {
    let n = grid.width() as i32;
    let mut seen = HashSet::from([(2, 2)]);
    let mut queue = VecDeque::from([(2, 2)]);
    while let Some((x, y)) = queue.pop_front() {
        if grid.get(x, y).is_none() && (x, y) != (1, 1) {
            return (x, y);
        }
        for (dx, dy) in DIRS {
            let c = (x + dx, y + dy);
            if c.0 >= 1 && c.1 >= 1 && c.0 <= n - 2 && c.1 <= n - 2 && seen.insert(c) {
                queue.push_back(c);
            }
        }
    }
    panic!("no free cell")
}

/// The 9×9 single-river crossing, built independently.
fn crossing(vertical: Option<i32>, horizontal: Option<i32>, opening: (i32, i32)) -> Grid {
    let mut g = Grid::new(9, 9);
    for y in 0..9 {
        for x in 0..9 {
            let border = x == 0 || y == 0 || x == 8 || y == 8;
            let river = vertical == Some(x) || horizontal == Some(y);
            if border || (river && (x, y) != opening) {
                g.set(x, y, Some(Object::WALL));
            }
        }
    }
    g.set(7, 7, Some(Object::of(Kind::Goal)));
    g
}

#[test]
fn leader_start_fix_on_every_single_river_map() {
    let mut env = PersonFollowing::new(PersonFollowingConfig::default(), 1, 0).unwrap();
    let mut cases = 0;
    for line in [2, 4, 6] {
        for along in 1..=7 {
            for is_vertical in [true, false] {
                let (vertical, horizontal, opening) = if is_vertical {
                    (Some(line), None, (line, along))
                } else {
                    (None, Some(line), (along, line))
                };
                let v: Vec<i32> = vertical.into_iter().collect();
                let h: Vec<i32> = horizontal.into_iter().collect();
                env.reset_crossing(&v, &h, &[opening]);
                let want = crossing(vertical, horizontal, opening);
                let what = format!("v={v:?} h={h:?} opening={opening:?}");
                assert_eq!(env.grid(), &want, "{what}: a wall was overwritten or is missing");
                assert_eq!(env.goal(), (7, 7), "{what}");
                assert_eq!(env.follower(), pose(1, 1, 0), "{what}");
                let l = env.leader();
                assert_eq!(l.dir, 0, "{what}: the leader faces right");
                assert!(
                    env.grid().get(l.x, l.y).is_none(),
                    "{what}: leader on {:?}",
                    env.grid().get(l.x, l.y)
                );
                assert_ne!((l.x, l.y), (1, 1), "{what}");
                if want.get(2, 2).is_none() {
                    assert_eq!((l.x, l.y), (2, 2), "{what}");
                } else {
                    assert_eq!((l.x, l.y), bfs_free_cell(&want), "{what}");
                }
                // Spot checks by hand: a river through (2,2) pushes the leader to its first free
                // BFS neighbour.
                let hand = match (vertical, horizontal, opening) {
                    (_, _, (2, 2)) => (2, 2),
                    (Some(2), _, _) => (3, 2),
                    (_, Some(2), (3, 2)) => (3, 2),
                    (_, Some(2), _) => (2, 3),
                    _ => (2, 2),
                };
                assert_eq!((l.x, l.y), hand, "{what}");
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 42);
}

#[test]
fn leader_start_skips_the_follower_cell() {
    // Rivers on columns 2, 3 and rows 2, 3 (openings far away) wall off every cell within two
    // steps of (2,2) except the follower's (1,1), which BFS order reaches first: the leader
    // must go on to (4,1), the first free cell of the next ring.
    let mut env = PersonFollowing::new(PersonFollowingConfig::default(), 1, 0).unwrap();
    env.reset_crossing(&[2, 3], &[2, 3], &[(2, 7), (3, 7), (7, 2), (7, 3)]);
    assert!(env.grid().get(1, 1).is_none());
    assert_eq!(bfs_free_cell(env.grid()), (4, 1));
    assert_eq!(env.leader(), pose(4, 1, 0));
    assert_eq!(env.follower(), pose(1, 1, 0));
}

/// The single river line (vertical?, coordinate) and its opening's position along it.
fn find_river(grid: &Grid) -> ((bool, i32), i32) {
    let interior_walls: Vec<(i32, i32)> = (1..8)
        .flat_map(|y| (1..8).map(move |x| (x, y)))
        .filter(|&(x, y)| grid.get(x, y).map(|o| o.kind) == Some(Kind::Wall))
        .collect();
    assert_eq!(interior_walls.len(), 6, "one river of 7 cells with one opening: {interior_walls:?}");
    let mut found = Vec::new();
    for line in [2, 4, 6] {
        for is_vertical in [true, false] {
            let cell = |k: i32| if is_vertical { (line, k) } else { (k, line) };
            let open: Vec<i32> = (1..8).filter(|&k| grid.get(cell(k).0, cell(k).1).is_none()).collect();
            if open.len() == 1 {
                found.push(((is_vertical, line), open[0]));
            }
        }
    }
    assert_eq!(found.len(), 1, "exactly one line with exactly one opening: {found:?}");
    let ((is_vertical, line), _) = found[0];
    for &(x, y) in &interior_walls {
        assert_eq!(if is_vertical { x } else { y }, line, "wall ({x},{y}) off the river");
    }
    found[0]
}

#[test]
fn random_maps_have_one_river_with_one_opening_drawn_uniformly() {
    // The published generator as it is: every map, not only the training split's.
    let mut env =
        PersonFollowing::with_split(PersonFollowingConfig::default(), 2024, 3, super::Split::Any).unwrap();
    let mut lines: HashMap<(bool, i32), usize> = HashMap::new();
    let mut openings: HashMap<i32, usize> = HashMap::new();
    let mut pairs: HashSet<((bool, i32), i32)> = HashSet::new();
    let resets = 600;
    for _ in 0..resets {
        env.reset();
        let g = env.grid();
        let (line, along) = find_river(g);
        *lines.entry(line).or_default() += 1;
        *openings.entry(along).or_default() += 1;
        pairs.insert((line, along));
        assert_eq!(g.get(7, 7), Some(Object::of(Kind::Goal)));
        for k in 0..9 {
            for c in [(k, 0), (k, 8), (0, k), (8, k)] {
                assert_eq!(g.get(c.0, c.1), Some(Object::WALL));
            }
        }
        assert_eq!(env.follower(), pose(1, 1, 0));
        let l = env.leader();
        assert!(g.get(l.x, l.y).is_none() && (l.x, l.y) != (1, 1) && l.dir == 0);
        assert_eq!((l.x, l.y), bfs_free_cell(g));
    }
    assert_eq!(lines.len(), 6, "{lines:?}");
    assert_eq!(openings.len(), 7, "{openings:?}");
    assert_eq!(pairs.len(), 42, "every line with every opening");
    // 100 expected per line (sd ≈ 9), 86 per opening position (sd ≈ 8.6).
    for (line, &c) in &lines {
        assert!((60..=140).contains(&c), "line {line:?} drawn {c} times of {resets}");
    }
    for (k, &c) in &openings {
        assert!((45..=130).contains(&c), "opening {k} drawn {c} times of {resets}");
    }
}

// ---------------------------------------------------------------------------------------------
// 6. The leader's plan respects orientation
// ---------------------------------------------------------------------------------------------

#[test]
fn leader_follows_a_shortest_pose_plan_one_action_at_a_time() {
    // max_waits 0: the leader never waits, so it moves on every step.
    let cfg = PersonFollowingConfig { max_waits: 0, ..never_lost() };
    let grid = grid_of(MAZE);
    let goal = goal_of(&grid);
    let walk = |x: i32, y: i32| walkable(&grid, x, y);
    let mut dist_memo: HashMap<Pose, usize> = HashMap::new();
    let mut dist = |p: Pose| *dist_memo.entry(p).or_insert_with(|| world_dist(&grid, p, goal));
    let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
    let mut turns_needed = 0;
    for y in 1..8 {
        for x in 1..8 {
            if !walk(x, y) || (x, y) == goal {
                continue;
            }
            for dir in 0..4 {
                let start = pose(x, y, dir);
                env.reset_custom(&grid, pose(1, 1, 0), start, goal).unwrap();
                let plan_len = dist(start);
                let mut moves = 0;
                while (env.leader().x, env.leader().y) != goal {
                    let before = env.leader();
                    let s = step(&mut env, STAY);
                    let after = env.leader();
                    moves += 1;
                    let single = after == turn_left(before)
                        || after == turn_right(before)
                        || (after == ahead(before) && walk(after.x, after.y));
                    assert!(single, "from {start:?}: {before:?} -> {after:?} is not one action");
                    assert!(walk(after.x, after.y), "the leader entered a wall at {after:?}");
                    assert_eq!(dist(after) + 1, dist(before), "from {start:?}: {before:?} -> {after:?}");
                    if (after.x, after.y) != goal {
                        assert!(running(&s), "{s:?}");
                    }
                    assert!(moves <= plan_len, "from {start:?}: more moves than the plan's {plan_len}");
                }
                assert_eq!(moves, plan_len, "from {start:?}");
                if plan_len > (goal.0 - x).unsigned_abs() as usize + (goal.1 - y).unsigned_abs() as usize {
                    turns_needed += 1;
                }
            }
        }
    }
    assert!(turns_needed > 0);
}

#[test]
fn leader_turns_around_instead_of_stepping_backwards() {
    // Facing away from the goal (7,1) in an open row: turn, turn, then 4 forward = 6 moves; an
    // orientation-free plan would take 4.
    let cfg = PersonFollowingConfig { max_waits: 0, ..never_lost() };
    let mut env = task(cfg, ROW1_EAST, pose(1, 7, 0), pose(3, 1, 2));
    let mut trail = Vec::new();
    for _ in 0..6 {
        step(&mut env, STAY);
        trail.push(env.leader());
    }
    assert_eq!(trail[1], pose(3, 1, 0), "two turns first: {trail:?}");
    assert_eq!(&trail[2..], &[pose(4, 1, 0), pose(5, 1, 0), pose(6, 1, 0), pose(7, 1, 0)]);
}

// ---------------------------------------------------------------------------------------------
// 7. The local planner
// ---------------------------------------------------------------------------------------------

fn view_walkable(img: &[u8], vs: usize, vx: i32, vy: i32) -> bool {
    if !(0..vs as i32).contains(&vx) || !(0..vs as i32).contains(&vy) {
        return false;
    }
    if (vx, vy) == (vs as i32 / 2, vs as i32 - 1) {
        return true;
    }
    let [id, _, state] = pixel(img, vs, vx, vy);
    id == Kind::Empty as u8
        || id == Kind::Floor as u8
        || id == Kind::Goal as u8
        || (id == Kind::Door as u8 && state == DOOR_OPEN)
}

/// Applies a plan's actions in view coordinates; every forward must land on a walkable cell.
fn run_view_plan(img: &[u8], vs: usize, from: Pose, actions: &[u8]) -> Pose {
    let mut p = from;
    for &a in actions {
        p = match a {
            LEFT => turn_left(p),
            RIGHT => turn_right(p),
            FORWARD => {
                let q = ahead(p);
                assert!(view_walkable(img, vs, q.x, q.y), "plan {actions:?} walks into view cell {q:?}");
                q
            }
            other => panic!("a real plan action is never {other}"),
        };
    }
    p
}

fn check_planner(cfg: PersonFollowingConfig, text: &str, follower: Pose) -> usize {
    let grid = grid_of(text);
    let vs = cfg.view_size;
    let h = cfg.horizon;
    let start = pose(vs as i32 / 2, vs as i32 - 1, 3);
    let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
    let mut checked = 0;
    for y in 1..8 {
        for x in 1..8 {
            if !walkable(&grid, x, y) || (x, y) == (follower.x, follower.y) || !in_window(follower, vs, x, y)
            {
                continue;
            }
            for dir in 0..4u8 {
                let leader = pose(x, y, dir);
                env.reset_custom(&grid, follower, leader, goal_of(&grid)).unwrap();
                let est = env.leader_estimate();
                let (vx, vy) = view_cell(vs, offsets(follower, x, y));
                let rel_heading = (dir + 4 - follower.dir) % 4;
                assert!(est.known && est.visible && est.age == 0, "{leader:?}: {est:?}");
                assert_eq!((est.vx as i32, est.vy as i32, est.heading), (vx, vy, rel_heading), "{leader:?}");
                // In the view frame the follower faces up (3); the leader's view heading is
                // up turned by the relative heading.
                let target = pose(vx, vy, (3 + rel_heading) % 4);
                let img = env.ego_image().to_vec();
                let walk = |a: i32, b: i32| view_walkable(&img, vs, a, b);
                let n = pose_bfs(walk, start, |p| p == target).expect("open view: reachable");
                let plan = env.plan().to_vec();
                assert_eq!(plan.len(), h);
                let real = n.min(h);
                assert_eq!(env.plan_info(), (real, true), "{follower:?} -> {leader:?}");
                assert!(plan[real..].iter().all(|&a| a == STAY), "padding: {plan:?}");
                let end = run_view_plan(&img, vs, start, &plan[..real]);
                if n <= h {
                    assert_eq!(end, target, "{follower:?} -> {leader:?}: plan {plan:?}");
                } else {
                    // Truncated at H: a prefix of a shortest plan.
                    let rest = pose_bfs(walk, end, |p| p == target).unwrap();
                    assert_eq!(rest, n - h, "{follower:?} -> {leader:?}: plan {plan:?}");
                }
                checked += 1;
            }
        }
    }
    checked
}

#[test]
fn local_plan_reaches_the_leader_view_pose_with_heading() {
    let cfg = PersonFollowingConfig::default();
    // Four follower headings, each with a 5×5 window inside the open room; then a wall block.
    let mut checked = 0;
    for f in [pose(4, 6, 3), pose(2, 4, 0), pose(6, 4, 2), pose(4, 2, 1)] {
        checked += check_planner(cfg, OPEN, f);
        checked += check_planner(cfg, BLOCK, f);
    }
    assert!(checked > 300, "{checked}");
}

#[test]
fn local_plan_is_truncated_at_the_horizon_and_padded() {
    let cfg = PersonFollowingConfig { horizon: 3, ..PersonFollowingConfig::default() };
    let checked = check_planner(cfg, BLOCK, pose(4, 6, 3));
    assert!(checked > 50);
    // A hand-checked case: leader two cells ahead, one left, facing left, horizon 8:
    // forward, forward, left, forward (view (1,2) facing left) = 4 actions, then stay.
    let mut env = default_task(OPEN, pose(4, 6, 3), pose(3, 4, 2));
    assert_eq!(env.plan_info(), (4, true));
    assert_eq!(env.plan(), &[FORWARD, FORWARD, LEFT, FORWARD, STAY, STAY, STAY, STAY]);
    // A plan is a sequence of actions, not only a cell: facing down there adds two turns.
    env.reset_custom(&grid_of(OPEN), pose(4, 6, 3), pose(3, 4, 1), (7, 7)).unwrap();
    let (n, reached) = env.plan_info();
    assert!(reached);
    assert_eq!(n, 5, "{:?}", env.plan());
}

#[test]
fn local_plan_is_all_stay_when_the_leader_was_never_seen() {
    // Leader behind the follower: never seen.
    let env = default_task(OPEN, pose(4, 4, 2), pose(6, 6, 0));
    let est = env.leader_estimate();
    assert!(!est.known && !est.visible);
    assert_eq!(est.age, u16::MAX);
    assert_eq!(env.plan(), &[STAY; 8]);
    assert_eq!(env.plan_info(), (0, false));
}

#[test]
fn the_reactive_follower_acts_on_its_current_view_alone() {
    // The same current view (follower at (4,4), the leader out of view at (4,1)) reached with two
    // histories: `seen` saw the leader ahead and turned away from it, `fresh` never saw it. The
    // follower with memory tells them apart (it turns back to where it last saw the leader, or
    // right when it never did); the reactive one must not.
    for (turn, memory) in [(RIGHT, (LEFT, RIGHT)), (LEFT, (RIGHT, RIGHT))] {
        let mut seen = default_task(OPEN, pose(4, 4, 3), pose(4, 1, 0));
        assert!(seen.leader_estimate().visible);
        step(&mut seen, turn);
        let mut fresh = default_task(OPEN, seen.follower(), pose(4, 1, 0));
        assert_eq!(seen.leader(), fresh.leader(), "the leader waited while unseen");
        assert_eq!(seen.ego_image(), fresh.ego_image());
        assert!(!seen.leader_estimate().visible && !fresh.leader_estimate().visible);
        assert!(seen.leader_estimate().known && !fresh.leader_estimate().known, "the histories differ");
        assert_eq!(
            (scripted_reactive(&mut seen), scripted_reactive(&mut fresh)),
            (LEFT, LEFT),
            "turned {turn}"
        );
        assert_eq!((scripted_follower(&mut seen), scripted_follower(&mut fresh)), memory, "turned {turn}");
    }
}

#[test]
fn the_reactive_follower_heads_for_a_visible_leader_and_turns_when_it_sees_none() {
    // Leader three cells ahead: forward; beside it on the left: left; out of view: a left turn.
    let mut ahead = default_task(OPEN, pose(4, 4, 3), pose(4, 1, 0));
    assert_eq!(scripted_reactive(&mut ahead), FORWARD);
    let mut left = default_task(OPEN, pose(4, 4, 3), pose(2, 4, 0));
    assert!(left.leader_estimate().visible);
    assert_eq!(scripted_reactive(&mut left), LEFT);
    let mut behind = default_task(OPEN, pose(4, 4, 2), pose(6, 6, 0));
    assert!(!behind.leader_estimate().visible);
    assert_eq!(scripted_reactive(&mut behind), LEFT);
}

// ---------------------------------------------------------------------------------------------
// 8. Images: the follower's without the leader, the leader's without the follower
// ---------------------------------------------------------------------------------------------

#[test]
fn ego_and_leader_images_are_plain_views_without_the_other_agent() {
    let grid = grid_of(BLOCK);
    let mut differs_by_see_through = false;
    let mut leader_cell_seen = 0;
    for see_through in [true, false] {
        let cfg = PersonFollowingConfig { see_through, ..never_lost() };
        let vs = cfg.view_size;
        let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
        let followers = [pose(1, 1, 0), pose(2, 4, 0), pose(4, 6, 3), pose(6, 2, 1), pose(5, 5, 2)];
        let leaders = [pose(3, 4, 0), pose(5, 3, 3), pose(2, 2, 1), pose(6, 6, 2)];
        for &l in &leaders {
            let mut reference: Option<Vec<u8>> = None;
            for &f in &followers {
                env.reset_custom(&grid, f, l, (7, 7)).unwrap();
                let ego = env.ego_image().to_vec();
                assert_eq!(ego, view_of(&grid, f, vs, see_through), "ego at {f:?}");
                assert!(ego.chunks(3).all(|c| c[0] != Kind::Agent as u8), "agent id in ego view");
                let li = env.leader_image().to_vec();
                assert_eq!(li, view_of(&grid, l, vs, see_through), "leader image at {l:?}");
                assert!(li.chunks(3).all(|c| c[0] != Kind::Agent as u8));
                // The leader image does not depend on where the follower stands.
                match &reference {
                    None => reference = Some(li),
                    Some(r) => assert_eq!(r, &li, "leader image changed with the follower at {f:?}"),
                }
                if env.leader_estimate().visible {
                    let (vx, vy) = view_cell(vs, offsets(f, l.x, l.y));
                    assert_eq!(pixel(&ego, vs, vx, vy), [Kind::Empty as u8, 0, 0]);
                    leader_cell_seen += 1;
                }
                if see_through {
                    differs_by_see_through |= ego != view_of(&grid, f, vs, false);
                }
            }
        }
        // And along an episode, with both agents moving.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        env.reset_custom(&grid, pose(1, 1, 0), pose(2, 2, 0), (7, 7)).unwrap();
        for _ in 0..60 {
            step(&mut env, rng.random_range(0..4));
            assert_eq!(env.ego_image(), &view_of(&grid, env.follower(), vs, see_through)[..]);
            assert_eq!(env.leader_image(), &view_of(&grid, env.leader(), vs, see_through)[..]);
        }
    }
    assert!(differs_by_see_through, "the occluded variant never hid anything: the test is vacuous");
    assert!(leader_cell_seen > 0);
}

#[test]
fn occluded_variant_hides_a_leader_behind_a_wall() {
    // Follower at (4,5) facing up; the leader at (4,2) behind a wall row spanning the window.
    let grid = grid_of(WALL_ROW);
    let l = pose(4, 2, 0);
    let f = pose(4, 5, 3);
    for (see_through, visible) in [(true, true), (false, false)] {
        let cfg = PersonFollowingConfig { see_through, ..PersonFollowingConfig::default() };
        let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
        env.reset_custom(&grid, f, l, (7, 7)).unwrap();
        assert_eq!(env.leader_estimate().visible, visible, "see_through {see_through}");
    }
}

// ---------------------------------------------------------------------------------------------
// 9. Odometry of the last seen relative pose
// ---------------------------------------------------------------------------------------------

/// The last seen relative pose in the follower's frame: (ahead, right) offsets and heading.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Relative {
    ahead: i32,
    right: i32,
    heading: u8,
}

impl Relative {
    fn of(follower: Pose, leader: Pose) -> Relative {
        let (ahead, right) = offsets(follower, leader.x, leader.y);
        Relative { ahead, right, heading: (leader.dir + 4 - follower.dir) % 4 }
    }

    /// Dead reckoning for one follower action. Turning left makes the old left the new ahead
    /// and the old ahead the new right: (a, r) -> (-r, a), and the leader's heading relative to
    /// ours grows by one quarter; turning right is the inverse. A forward move that happened
    /// brings the leader one cell closer ahead.
    fn after(self, action: u8, moved: bool) -> Relative {
        let Relative { ahead, right, heading } = self;
        match action {
            LEFT => Relative { ahead: -right, right: ahead, heading: (heading + 1) % 4 },
            RIGHT => Relative { ahead: right, right: -ahead, heading: (heading + 3) % 4 },
            FORWARD if moved => Relative { ahead: ahead - 1, ..self },
            _ => self,
        }
    }
}

#[test]
fn last_seen_pose_follows_the_follower_by_dead_reckoning() {
    let cfg = never_lost();
    let vs = cfg.view_size;
    // The leader at (5,4) heads for (7,7); the follower turns its back and walks away to the
    // west wall (the last forward is blocked), turns around, and comes back until it sees it.
    let mut env = task(cfg, OPEN, pose(4, 4, 0), pose(5, 4, 0));
    let actions = [
        LEFT, LEFT, FORWARD, FORWARD, LEFT, RIGHT, FORWARD, FORWARD, STAY, FORWARD, RIGHT, RIGHT, FORWARD,
        FORWARD, LEFT, FORWARD, FORWARD, RIGHT, FORWARD, RIGHT, FORWARD, FORWARD, LEFT, FORWARD,
    ];
    let mut rel = Relative::of(env.follower(), env.leader());
    let mut age = 0u16;
    let (mut max_age, mut blocked_unseen, mut resighted, mut turns_unseen) = (0, 0, 0, 0);
    let mut was_visible = env.leader_estimate().visible;
    assert!(was_visible);
    for (k, &a) in actions.iter().enumerate() {
        let before = env.follower();
        let front_walkable = walkable(env.grid(), ahead(before).x, ahead(before).y);
        step(&mut env, a);
        let moved = a == FORWARD && front_walkable;
        assert_eq!(env.follower() != before, a != STAY && (a != FORWARD || moved), "step {k}");
        let est = env.leader_estimate();
        assert!(est.known);
        if est.visible {
            rel = Relative::of(env.follower(), env.leader());
            if !was_visible {
                resighted += 1;
            }
            age = 0;
        } else {
            rel = rel.after(a, moved);
            age += 1;
            max_age = max_age.max(age);
            blocked_unseen += (a == FORWARD && !moved) as u32;
            turns_unseen += (a == LEFT || a == RIGHT) as u32;
        }
        assert_eq!(est.age, age, "step {k}");
        let (vx, vy) = view_cell(vs, (rel.ahead, rel.right));
        assert_eq!((est.vx as i32, est.vy as i32, est.heading), (vx, vy, rel.heading), "step {k}: {est:?}");
        was_visible = est.visible;
    }
    assert!(max_age >= 5, "the leader was out of sight for {max_age} steps at most");
    assert!(blocked_unseen >= 1, "no blocked forward while the leader was unseen");
    assert!(turns_unseen >= 3, "too few turns while the leader was unseen");
    assert!(resighted >= 1, "the leader was never seen again");
}

// ---------------------------------------------------------------------------------------------
// 10. The batched environment
// ---------------------------------------------------------------------------------------------

/// Names of the `BatchObs` fields in which `a` and `b` differ (rewards compared bit for bit).
fn obs_diff(a: &BatchObs, b: &BatchObs) -> Vec<&'static str> {
    let bits = |v: &[f32]| v.iter().map(|r| r.to_bits()).collect::<Vec<_>>();
    let (x, y) = (&a.obs, &b.obs);
    let fields = [
        ("ego_image", x.ego_image == y.ego_image),
        ("direction", x.direction == y.direction),
        ("flags", x.flags == y.flags),
        ("leader", x.leader == y.leader),
        ("plan", x.plan == y.plan),
        ("leader_image", x.leader_image == y.leader_image),
        ("leader_pose", x.leader_pose == y.leader_pose),
        ("reward", bits(&x.reward) == bits(&y.reward)),
        ("episode", x.episode == y.episode),
        ("follower_pose", a.follower_pose == b.follower_pose),
        ("distance", a.distance == b.distance),
        ("episode_return", bits(&a.episode_return) == bits(&b.episode_return)),
    ];
    fields.into_iter().filter(|&(_, same)| !same).map(|(name, _)| name).collect()
}

fn assert_same_obs(a: &BatchObs, b: &BatchObs, when: &str) {
    assert_eq!(obs_diff(a, b), Vec::<&str>::new(), "{when}: these fields differ");
}

#[test]
fn batch_is_deterministic_per_seed_across_auto_resets() {
    let cfg = PersonFollowingConfig::default();
    let b = 8;
    let mut e1 = BatchEnv::new(cfg, b, 11).unwrap();
    let mut e2 = BatchEnv::new(cfg, b, 11).unwrap();
    let mut e3 = BatchEnv::new(cfg, b, 12).unwrap();
    let (mut o1, mut o2, mut o3) = (BatchObs::new(&cfg, b), BatchObs::new(&cfg, b), BatchObs::new(&cfg, b));
    e1.observe(&mut o1);
    e2.observe(&mut o2);
    e3.observe(&mut o3);
    assert_same_obs(&o1, &o2, "reset");
    assert!((0..b).all(|i| o1.obs.flag(i, flags::IS_FIRST)));
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut actions = vec![0u8; b];
    let mut resets = 0;
    let mut differs = !obs_diff(&o1, &o3).is_empty();
    for t in 0..500 {
        actions.iter_mut().for_each(|a| *a = rng.random_range(0..4));
        e1.step(&actions, &mut o1).unwrap();
        e2.step(&actions, &mut o2).unwrap();
        e3.step(&actions, &mut o3).unwrap();
        assert_same_obs(&o1, &o2, &format!("step {t}"));
        differs |= !obs_diff(&o1, &o3).is_empty();
        resets += (0..b).filter(|&i| o1.obs.flag(i, flags::IS_FIRST)).count();
    }
    assert!(resets >= 8, "only {resets} auto-resets in 500 steps");
    assert!(differs, "seeds 11 and 12 gave the same 500 steps");
    // Streams of one batch are seeded apart: their first maps are not all the same.
    let e = BatchEnv::new(cfg, b, 11).unwrap();
    let maps: HashSet<_> = e.envs().iter().map(|env| format!("{:?}", env.grid())).collect();
    assert!(maps.len() > 1);
}

#[test]
fn batch_auto_resets_on_the_next_step() {
    let cfg = PersonFollowingConfig::default();
    let b = 8;
    let mut env = BatchEnv::new(cfg, b, 3).unwrap();
    let mut out = BatchObs::new(&cfg, b);
    env.observe(&mut out);
    let mut prev = out.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut actions = vec![0u8; b];
    let mut resets = 0;
    let mut steps = vec![0u32; b];
    for _ in 0..400 {
        actions.iter_mut().for_each(|a| *a = rng.random_range(0..4));
        env.step(&actions, &mut out).unwrap();
        for (i, (env_i, steps_i)) in env.envs().iter().zip(&mut steps).enumerate() {
            if prev.ended(i) {
                resets += 1;
                *steps_i = 0;
                assert!(out.obs.flag(i, flags::IS_FIRST), "stream {i}");
                assert_eq!(out.obs.reward[i], 0.0);
                assert!(!out.ended(i));
                assert_eq!(out.obs.end_of(i), End::Running);
                assert_eq!(out.obs.episode[i], prev.obs.episode[i] + 1);
                assert_eq!(out.episode_return[i], 0.0);
                assert_eq!(&out.follower_pose[i * 3..i * 3 + 3], &[1, 1, 0]);
                assert_eq!(env_i.step_count(), 0);
            } else {
                *steps_i += 1;
                assert!(!out.obs.flag(i, flags::IS_FIRST), "stream {i}");
                assert_eq!(out.obs.episode[i], prev.obs.episode[i]);
                assert_eq!(env_i.step_count(), *steps_i);
                let want = prev.episode_return[i] + out.obs.reward[i];
                assert!((out.episode_return[i] - want).abs() < 1e-3, "stream {i}: return");
            }
            assert_eq!(out.obs.episode[i], obs::episode_id(i, env_i.episode()));
        }
        prev = out.clone();
    }
    assert!(resets >= 8, "only {resets} resets");
}

#[test]
fn a_bad_action_is_refused_and_changes_nothing() {
    let cfg = PersonFollowingConfig::default();
    let b = 4;
    let mut env = BatchEnv::new(cfg, b, 8).unwrap();
    let mut out = BatchObs::new(&cfg, b);
    env.step(&[2, 2, 1, 0], &mut out).unwrap();
    let twin_env = env.clone();
    let snapshot = out.clone();
    for bad in [4u8, 7, 255] {
        assert_eq!(env.step(&[2, 1, bad, 0], &mut out), Err(TaskError::BadAction(bad)));
        assert_same_obs(&out, &snapshot, "after a refused step");
    }
    // Nothing moved, no generator was drawn from: both go on identically.
    let mut twin = twin_env;
    let mut twin_out = snapshot.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for t in 0..100 {
        let actions: Vec<u8> = (0..b).map(|_| rng.random_range(0..4)).collect();
        env.step(&actions, &mut out).unwrap();
        twin.step(&actions, &mut twin_out).unwrap();
        assert_same_obs(&out, &twin_out, &format!("step {t} after the refusal"));
    }
    // The single task refuses it too, without counting a step.
    let mut one = default_task(OPEN, pose(1, 1, 0), pose(2, 2, 0));
    assert_eq!(one.step(4), Err(TaskError::BadAction(4)));
    assert_eq!(one.step_count(), 0);
    assert_eq!(one.follower(), pose(1, 1, 0));
}
