//! The memoryless reactive follower of the ceiling table (SPEC §7, amended 2026-12-22): the
//! strongest baseline that holds no memory and no model of the leader's mind.
//!
//! Its action is a pure function of what the follower observes *now*: its view (leader removed)
//! and, when the leader stands in that view, the leader's view cell. Nothing is carried from one
//! step to the next (no last-seen pose, no odometry, no counter), which [`reactive_action`]'s
//! signature makes structural: it is handed the current observation and a scratch search whose
//! contents never outlive a call. The rule (DECISIONS 118):
//! * **leader in view:** the action whose next pose is closest to the leader's cell in plan
//!   distance *inside the current view* (its known passable cells), distance 1 counted as 0 (it
//!   keeps a cell of room), preferring forward, then left, right, stay: the rule of the other
//!   scripted followers, on the view instead of the map. When no path inside the view reaches
//!   the leader (a wall the view does not show a way around), it takes the first action of the
//!   local planner's fallback: towards the reachable view pose nearest the leader.
//! * **leader not in view:** a fixed turn left (without memory nothing says which side the
//!   leader went; a turn scans the surroundings in four steps).

use super::plan::{FORWARD, LEFT, PoseSearch, RIGHT, STAY, UNREACHABLE};
use crate::grid::Pose;
use crate::object::{DOOR_OPEN, Kind};

/// What the follower sees of the leader now: its cell in the current view and its heading
/// relative to the follower (0 = the same way).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LeaderInView {
    pub vx: i32,
    pub vy: i32,
    pub heading: u8,
}

/// The action taken while the leader is not in view.
pub const UNSEEN_TURN: u8 = LEFT;

/// Whether a view cell (by its encoding) is known to be passable: for the local planner and
/// the reactive follower.
#[inline]
pub(super) fn view_passable(image: &[u8], vs: usize, vx: i32, vy: i32) -> bool {
    let i = (vx as usize * vs + vy as usize) * 3;
    match Kind::from_id(image[i]) {
        Some(Kind::Empty | Kind::Floor | Kind::Goal) => true,
        Some(Kind::Door) => image[i + 2] == DOOR_OPEN,
        _ => false,
    }
}

/// The reactive follower's action from the current view `image` (`vs × vs × 3`, leader removed)
/// and the leader when it is in that view (see the module docs). `search` is scratch for a
/// `vs × vs` grid; its contents do not affect the result.
pub fn reactive_action(image: &[u8], vs: usize, leader: Option<LeaderInView>, search: &mut PoseSearch) -> u8 {
    let Some(l) = leader else {
        return UNSEEN_TURN;
    };
    // The follower in its own view: bottom centre, facing up.
    let me = Pose::new(vs as i32 / 2, vs as i32 - 1, 3);
    let passable = |x: i32, y: i32| (x, y) == (me.x, me.y) || view_passable(image, vs, x, y);
    let (fx, fy) = me.front();
    let forward = if passable(fx, fy) { Pose::new(fx, fy, me.dir) } else { me };
    let mut best = (UNREACHABLE, STAY);
    for (pose, a) in [(forward, FORWARD), (me.left(), LEFT), (me.right(), RIGHT), (me, STAY)] {
        let score = search.distance_to_cell(passable, pose, (l.vx, l.vy)).max(1);
        if score < best.0 {
            best = (score, a);
        }
    }
    if best.0 != UNREACHABLE {
        return best.1;
    }
    let target = Pose::new(l.vx, l.vy, (3 + l.heading) & 3);
    let mut plan = [STAY; 1];
    search.plan_to_pose(passable, me, target, &mut plan);
    plan[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::object::Object;

    const VS: usize = 5;

    /// A `VS × VS` view, empty floor except walls on the `walls` cells.
    fn view(walls: &[(i32, i32)]) -> Vec<u8> {
        let mut img = vec![0u8; VS * VS * 3];
        for vx in 0..VS {
            for vy in 0..VS {
                img[(vx * VS + vy) * 3] = Kind::Empty as u8;
            }
        }
        for &(vx, vy) in walls {
            let i = (vx as usize * VS + vy as usize) * 3;
            img[i..i + 3].copy_from_slice(&Object::of(Kind::Wall).encode());
        }
        img
    }

    fn act(img: &[u8], leader: Option<(i32, i32)>) -> u8 {
        let leader = leader.map(|(vx, vy)| LeaderInView { vx, vy, heading: 0 });
        reactive_action(img, VS, leader, &mut PoseSearch::new(VS, VS))
    }

    #[test]
    fn it_turns_left_whenever_the_leader_is_not_in_view() {
        for img in [view(&[]), view(&[(2, 3)]), view(&[(0, 0), (1, 2), (3, 3), (4, 4)])] {
            assert_eq!(act(&img, None), LEFT);
        }
    }

    #[test]
    fn it_moves_towards_a_visible_leader() {
        let open = view(&[]);
        assert_eq!(act(&open, Some((2, 1))), FORWARD, "ahead");
        assert_eq!(act(&open, Some((0, 4))), LEFT, "beside it, to the left");
        assert_eq!(act(&open, Some((4, 4))), RIGHT, "beside it, to the right");
        assert_eq!(act(&open, Some((4, 0))), FORWARD, "far ahead on the right: forward first");
        // A wall ahead with a gap on the left: around it, not into it.
        let wall = view(&[(1, 3), (2, 3), (3, 3), (4, 3)]);
        assert_eq!(act(&wall, Some((2, 1))), LEFT);
        // Right ahead: forward (distance 1 counts as 0, forward first).
        assert_eq!(act(&open, Some((2, 3))), FORWARD);
    }

    #[test]
    fn it_waits_when_its_view_shows_no_way_to_the_leader() {
        let river = view(&[(0, 3), (1, 3), (2, 3), (3, 3), (4, 3)]);
        assert_eq!(act(&river, Some((2, 1))), STAY);
    }

    #[test]
    fn the_scratch_search_does_not_carry_anything_between_calls() {
        let (a, b) = (view(&[(1, 3), (2, 3), (3, 3), (4, 3)]), view(&[]));
        let mut search = PoseSearch::new(VS, VS);
        let l = Some(LeaderInView { vx: 2, vy: 1, heading: 1 });
        let first = reactive_action(&a, VS, l, &mut search);
        for img in [&b, &a, &b] {
            reactive_action(img, VS, l, &mut search);
        }
        assert_eq!(reactive_action(&a, VS, l, &mut search), first);
    }
}
