//! Breadth-first search over poses (x, y, dir) with unit-cost `forward`, `left`, `right`: the
//! leader's shortest plan, the follower's plan distance `d`, and the follower's local planner
//! (SPEC §2). Every buffer is allocated once for the largest grid and reused: stamps instead of
//! clearing, a fixed ring instead of a growing queue.

use crate::grid::{Pose, dir_vec};

/// Follower/leader action ids inside the task: left, right, forward, stay.
pub const LEFT: u8 = 0;
/// Turn right.
pub const RIGHT: u8 = 1;
/// Move forward.
pub const FORWARD: u8 = 2;
/// Do nothing (MiniGrid's `done`).
pub const STAY: u8 = 3;

/// Distance value for "unreachable".
pub const UNREACHABLE: u16 = u16::MAX;

/// Reusable search state for grids of at most `width × height` cells.
#[derive(Clone, Debug)]
pub struct PoseSearch {
    width: i32,
    height: i32,
    stamp: u32,
    seen: Vec<u32>,
    dist: Vec<u16>,
    /// Predecessor pose index and the action that led here.
    parent: Vec<(u32, u8)>,
    queue: Vec<u32>,
}

impl PoseSearch {
    /// Buffers for a `width × height` grid.
    pub fn new(width: usize, height: usize) -> PoseSearch {
        let n = width * height * 4;
        PoseSearch {
            width: width as i32,
            height: height as i32,
            stamp: 0,
            seen: vec![0; n],
            dist: vec![0; n],
            parent: vec![(0, 0); n],
            queue: vec![0; n],
        }
    }

    #[inline]
    fn index(&self, p: Pose) -> u32 {
        ((p.y * self.width + p.x) * 4 + p.dir as i32) as u32
    }

    #[inline]
    fn pose(&self, i: u32) -> Pose {
        let i = i as i32;
        let cell = i / 4;
        Pose::new(cell % self.width, cell / self.width, (i % 4) as u8)
    }

    #[inline]
    fn inside(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && x < self.width && y < self.height
    }

    fn next_stamp(&mut self) -> u32 {
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.seen.fill(0);
            self.stamp = 1;
        }
        self.stamp
    }

    /// Fills `out[pose]` with the number of actions from each pose to any pose on `goal`
    /// (backward search; `UNREACHABLE` where none). `out` is indexed `(y·w + x)·4 + dir`.
    pub fn field_to_cell(&mut self, passable: impl Fn(i32, i32) -> bool, goal: (i32, i32), out: &mut [u16]) {
        assert_eq!(out.len(), self.seen.len());
        out.fill(UNREACHABLE);
        let (mut head, mut tail) = (0usize, 0usize);
        if !self.inside(goal.0, goal.1) {
            return;
        }
        for dir in 0..4 {
            let i = self.index(Pose::new(goal.0, goal.1, dir));
            out[i as usize] = 0;
            self.queue[tail] = i;
            tail += 1;
        }
        while head < tail {
            let i = self.queue[head];
            head += 1;
            let p = self.pose(i);
            let d = out[i as usize] + 1;
            // Poses from which one action reaches p: turning into p's direction, or stepping
            // forward from the cell behind p.
            let (dx, dy) = dir_vec(p.dir);
            let behind = Pose::new(p.x - dx, p.y - dy, p.dir);
            let preds = [p.left(), p.right(), behind];
            for (k, q) in preds.into_iter().enumerate() {
                if k == 2 && !(self.inside(q.x, q.y) && passable(q.x, q.y)) {
                    continue;
                }
                let j = self.index(q) as usize;
                if out[j] == UNREACHABLE {
                    out[j] = d;
                    self.queue[tail] = j as u32;
                    tail += 1;
                }
            }
        }
    }

    /// Plan distance (turns count) from `from` to every cell, the least over the headings it can
    /// be entered with, into `out[y·w + x]` (`UNREACHABLE` where none).
    pub fn cell_distances_from(&mut self, passable: impl Fn(i32, i32) -> bool, from: Pose, out: &mut [u16]) {
        assert_eq!(out.len() * 4, self.seen.len());
        self.search(&passable, from, |_| false, None);
        out.fill(UNREACHABLE);
        for (i, (&seen, &d)) in self.seen.iter().zip(&self.dist).enumerate() {
            if seen == self.stamp {
                out[i / 4] = out[i / 4].min(d);
            }
        }
    }

    /// Forward search from `from`; returns the plan length to the first pose accepted by
    /// `is_goal`, recording parents so [`PoseSearch::write_plan`] can read the plan back.
    /// With `best` given, also tracks the reached pose of least `best` score as a fallback.
    fn search(
        &mut self,
        passable: &impl Fn(i32, i32) -> bool,
        from: Pose,
        is_goal: impl Fn(Pose) -> bool,
        best: Option<&dyn Fn(Pose, u16) -> u32>,
    ) -> (Option<u32>, u32) {
        let stamp = self.next_stamp();
        let start = self.index(from);
        self.seen[start as usize] = stamp;
        self.dist[start as usize] = 0;
        self.queue[0] = start;
        let (mut head, mut tail) = (0usize, 1usize);
        let mut best_i = start;
        let mut best_score = best.map_or(u32::MAX, |f| f(from, 0));
        while head < tail {
            let i = self.queue[head];
            head += 1;
            let p = self.pose(i);
            if is_goal(p) {
                return (Some(i), i);
            }
            let d = self.dist[i as usize];
            if let Some(f) = best {
                let s = f(p, d);
                if s < best_score {
                    best_score = s;
                    best_i = i;
                }
            }
            let (fx, fy) = p.front();
            let succ = [(p.left(), LEFT), (p.right(), RIGHT), (Pose::new(fx, fy, p.dir), FORWARD)];
            for (q, a) in succ {
                if a == FORWARD && !(self.inside(q.x, q.y) && passable(q.x, q.y)) {
                    continue;
                }
                let j = self.index(q) as usize;
                if self.seen[j] != stamp {
                    self.seen[j] = stamp;
                    self.dist[j] = d + 1;
                    self.parent[j] = (i, a);
                    self.queue[tail] = j as u32;
                    tail += 1;
                }
            }
        }
        (None, best_i)
    }

    /// Length of the shortest pose plan from `from` to any pose on `cell` (turns count).
    pub fn distance_to_cell(
        &mut self,
        passable: impl Fn(i32, i32) -> bool,
        from: Pose,
        cell: (i32, i32),
    ) -> u16 {
        match self.search(&passable, from, |p| (p.x, p.y) == cell, None) {
            (Some(i), _) => self.dist[i as usize],
            (None, _) => UNREACHABLE,
        }
    }

    /// Writes the actions of the last search's path to pose index `end` into `out`, truncated to
    /// `out.len()` and padded with `STAY`; returns the number of real actions written.
    fn write_plan(&self, start: u32, end: u32, out: &mut [u8]) -> usize {
        let len = self.dist[end as usize] as usize;
        let n = len.min(out.len());
        out.fill(STAY);
        // Walk back from the end; only the first `n` actions are kept.
        let mut i = end;
        let mut k = len;
        while i != start {
            let (p, a) = self.parent[i as usize];
            k -= 1;
            if k < n {
                out[k] = a;
            }
            i = p;
        }
        n
    }

    /// Shortest plan from `from` to the exact pose `to`, written into `out` (horizon =
    /// `out.len()`, padded with `STAY`). When `to` cannot be reached (or lies outside), plans to
    /// the reachable pose nearest to it: least Manhattan distance to its cell, then fewest
    /// quarter turns from its heading, then fewest actions. Returns `(actions, reached)`.
    pub fn plan_to_pose(
        &mut self,
        passable: impl Fn(i32, i32) -> bool,
        from: Pose,
        to: Pose,
        out: &mut [u8],
    ) -> (usize, bool) {
        let score = |p: Pose, d: u16| -> u32 {
            let man = (p.x - to.x).unsigned_abs() + (p.y - to.y).unsigned_abs();
            let turns = match (p.dir as i32 - to.dir as i32).rem_euclid(4) {
                0 => 0,
                2 => 2,
                _ => 1,
            };
            (man * 4 + turns) * 65536 + d as u32
        };
        let start = self.index(from);
        let (hit, best) = self.search(&passable, from, |p| p == to, Some(&score));
        match hit {
            Some(end) => (self.write_plan(start, end, out), true),
            None => (self.write_plan(start, best, out), false),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open(w: i32, h: i32) -> impl Fn(i32, i32) -> bool {
        move |x, y| x > 0 && y > 0 && x < w - 1 && y < h - 1
    }

    #[test]
    fn field_counts_turns() {
        let mut s = PoseSearch::new(5, 5);
        let mut f = vec![0u16; 100];
        s.field_to_cell(open(5, 5), (3, 1), &mut f);
        let at = |x: i32, y: i32, d: i32| f[((y * 5 + x) * 4 + d) as usize];
        assert_eq!(at(3, 1, 2), 0);
        assert_eq!(at(1, 1, 0), 2); // two steps right
        assert_eq!(at(1, 1, 2), 4); // turn around, two steps
        assert_eq!(at(3, 3, 3), 2); // two steps up
        assert_eq!(at(3, 3, 1), 4);
        assert_eq!(at(0, 0, 0), UNREACHABLE); // wall cells are never entered
        assert_eq!(s.distance_to_cell(open(5, 5), Pose::new(1, 1, 2), (3, 1)), 4);
        assert_eq!(s.distance_to_cell(open(5, 5), Pose::new(1, 1, 0), (1, 1)), 0);
    }

    #[test]
    fn plan_respects_orientation_and_pads() {
        let mut s = PoseSearch::new(5, 5);
        let mut out = [9u8; 8];
        // from (2,3) facing up to (2,1) facing right: forward, forward, right
        let (n, ok) = s.plan_to_pose(open(5, 5), Pose::new(2, 3, 3), Pose::new(2, 1, 0), &mut out);
        assert!(ok);
        assert_eq!(&out[..n], &[FORWARD, FORWARD, RIGHT]);
        assert!(out[n..].iter().all(|&a| a == STAY));
        // horizon shorter than the plan: truncated, the first actions kept
        let mut short = [9u8; 2];
        let (n, ok) = s.plan_to_pose(open(5, 5), Pose::new(2, 3, 3), Pose::new(2, 1, 0), &mut short);
        assert_eq!((n, ok, short), (2, true, [FORWARD, FORWARD]));
        // unreachable target outside: nearest reachable pose instead
        let (_, ok) = s.plan_to_pose(open(5, 5), Pose::new(2, 3, 3), Pose::new(2, -3, 3), &mut out);
        assert!(!ok);
        assert_eq!(&out[..2], &[FORWARD, FORWARD]);
    }
}
