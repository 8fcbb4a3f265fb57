//! The person-following task (SPEC §2): a follower robot (the learner) escorts a leader through a
//! SimpleCrossing map to the goal.
//!
//! The leader is not an object in the grid: like MiniGrid's agent it lives beside it. That makes
//! the follower's `ego_image` leader-free and the leader's `leader_image` follower-free by
//! construction, and lets both agents share a cell.
//!
//! Per step, in this order: the follower takes a MiniGrid step; its view is generated; the leader
//! waits or moves; the reward is computed from the plan distance `d` after both moved; the
//! leader's view, the follower's estimate of the leader's relative pose and the local plan are
//! refreshed. Nothing here allocates after construction, with one exception: a v2 reset whose
//! winnability the scripted check cannot show runs the exact search, which allocates its visited
//! set (a few percent of resets).

use obs::End;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::{ConfigError, Generator, PersonFollowingConfig, Witness};
use super::plan::{FORWARD, LEFT, PoseSearch, RIGHT, STAY, UNREACHABLE};
use super::reactive::{LeaderInView, reactive_action, view_passable};
use super::split::{FNV_OFFSET, Split, episode_key, fnv};
use crate::grid::{Action, Grid, Pose};
use crate::minigrid::{MiniGrid, MiniGridConfig};
use crate::object::{Kind, Object};
use crate::view::{ViewScratch, gen_view, world_to_view};

/// Generated maps whose goal fields each stream keeps.
const FIELD_CACHE: usize = 64;

/// Follower actions: the record's table ([`obs::NUM_ACTIONS`]).
pub use obs::NUM_ACTIONS;

/// Draws a reset may make before it gives up on a configuration (no admissible episode).
const MAX_DRAWS: u32 = 100_000;

/// [`JointState::belief`] of a leader that knows where the goal is (v1/v2, and a v3 leader once
/// it has seen the goal).
pub const BELIEF_GOAL: u8 = u8::MAX;

/// Cells a searching leader (task v3) may believe the goal is on, in its order: v1's goal cell
/// (the bottom-right corner) first, then the other corners. `n` is the map's size.
fn search_cells(n: i32) -> [(i32, i32); 4] {
    [(n - 2, n - 2), (1, n - 2), (n - 2, 1), (1, 1)]
}

/// Everything the task's dynamics depend on besides the map and the goal: what the exact search
/// of [`super::ceiling`] keys its states by. Rewards, endings and next states are functions of
/// this and the action (checked against random episodes by the tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct JointState {
    pub follower: Pose,
    pub leader: Pose,
    /// The leader's waits in a row.
    pub waits: u32,
    /// Far steps in a row.
    pub lost: u32,
    /// Steps in a row the leader stood on the goal unseen (`end_unseen_at_goal`).
    pub home_unseen: u32,
    /// Steps taken this episode.
    pub step: u32,
    /// Where the leader believes the goal is: [`BELIEF_GOAL`] when it knows (v1/v2, or a v3
    /// leader that has seen it), else the index of the cell of its search list it is walking to
    /// (task v3, `leader_searches`).
    pub belief: u8,
}

/// Draws a stream's resets threw away, by reason (task v2 reports its rejection rate from these).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Redraws {
    /// Episodes accepted.
    pub accepted: u64,
    /// Episodes of the other split (training streams skip evaluation episodes and vice versa).
    pub other_split: u64,
    /// v2: no leader cell in view within `near`, or no goal cell far enough from the leader.
    pub no_start: u64,
    /// v2: episodes no follower can escort (the exact search said so).
    pub unwinnable: u64,
}

/// What the follower knows of the leader: its relative pose when visible, else the last seen
/// one carried along by the follower's own odometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LeaderEstimate {
    /// Whether the leader was seen at least once this episode.
    pub known: bool,
    /// Whether the leader is visible now.
    pub visible: bool,
    /// View column of the leader's cell in the follower's current frame (may lie outside the view
    /// once odometry carries it).
    pub vx: i16,
    /// View row (the follower sits at (vs/2, vs − 1) facing view-up).
    pub vy: i16,
    /// Leader heading minus follower heading, mod 4 (0 same way, 1 turned right, …).
    pub heading: u8,
    /// Steps since it was last seen (0 when visible; `u16::MAX` when never seen).
    pub age: u16,
}

/// What one step reports besides the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskStep {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// Plan distance from the follower to the leader after both moved.
    pub distance: u16,
    pub end: End,
}

/// Why a step was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum TaskError {
    #[error("action {0} is not a follower action (0 left, 1 right, 2 forward, 3 stay)")]
    BadAction(u8),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("custom layout is {got}x{got_h}, the task is configured for {want}x{want}")]
    LayoutSize { got: usize, got_h: usize, want: usize },
    #[error("{who} at ({x}, {y}) stands on a cell it cannot enter")]
    BadStart { who: &'static str, x: i32, y: i32 },
    #[error(
        "{draws} draws gave no {split:?} episode of this task: check size, rivers, near and min_goal_distance"
    )]
    NoEpisode { draws: u32, split: Split },
}

/// Whether an agent of the task may stand on a cell: enterable and not lava.
#[inline]
fn passable(grid: &Grid, x: i32, y: i32) -> bool {
    match grid.get(x, y) {
        None => true,
        Some(o) => o.can_overlap() && o.kind != Kind::Lava,
    }
}

/// One person-following episode stream, seeded once; `reset` draws the next map.
#[derive(Clone, Debug)]
pub struct PersonFollowing {
    cfg: PersonFollowingConfig,
    split: Split,
    rng: ChaCha8Rng,
    world: MiniGrid,
    leader: Pose,
    goal: (i32, i32),
    waits: u32,
    lost: u32,
    home_unseen: u32,
    /// [`JointState::belief`].
    belief: u8,
    /// v3: the searching leader's list of cells it can reach ([`search_cells`]) and their
    /// distance fields (`search_len` of them, each `n·n·4`).
    search: [(i32, i32); 4],
    search_len: usize,
    search_fields: Vec<u16>,
    /// The pose `leader_scratch`/`leader_image` were generated from (the map is fixed within an
    /// episode); `None` after the map changed.
    leader_view_pose: Option<Pose>,
    /// Steps update only what the dynamics need (no leader view, estimate or local plan): how the
    /// exact search and the generator's winnability check step.
    dynamics_only: bool,
    redraws: Redraws,
    /// The current episode's key ([`episode_key`]) and its map's (rivers and openings only).
    episode_key: u64,
    map_key: u64,
    last_seen: Option<Pose>,
    age: u16,
    visible: bool,
    episode: u64,
    episode_return: f64,
    last: TaskStep,
    goal_field: Vec<u16>,
    /// Goal fields of recently seen generated maps (the map depends only on its rivers and
    /// openings; 9×9 with one river has 42), keyed by a 64-bit hash of that description.
    layout_key: Option<u64>,
    field_keys: Vec<u64>,
    field_store: Vec<u16>,
    field_next: usize,
    world_search: PoseSearch,
    view_search: PoseSearch,
    ego_scratch: ViewScratch,
    leader_scratch: ViewScratch,
    ego_image: Vec<u8>,
    leader_image: Vec<u8>,
    plan: Vec<u8>,
    plan_len: usize,
    plan_reached: bool,
    // map generation buffers
    lines: Vec<(bool, i32)>,
    vertical: Vec<i32>,
    horizontal: Vec<i32>,
    path: Vec<bool>,
    openings: Vec<(i32, i32)>,
    cell_queue: Vec<(i32, i32)>,
    cell_seen: Vec<bool>,
    /// v2: the cells connected to (1,1), the candidates of a draw, plan distances from the leader.
    component: Vec<(i32, i32)>,
    candidates: Vec<(i32, i32)>,
    reach: Vec<u16>,
}

impl PersonFollowing {
    /// A training stream ([`Split::Train`]) with its own generator seeded by `(seed, stream)`,
    /// reset to its first episode.
    pub fn new(cfg: PersonFollowingConfig, seed: u64, stream: u64) -> Result<PersonFollowing, TaskError> {
        PersonFollowing::with_split(cfg, seed, stream, Split::Train)
    }

    /// A stream that draws only the episodes of `split` (see [`super::split`]).
    pub fn with_split(
        cfg: PersonFollowingConfig,
        seed: u64,
        stream: u64,
        split: Split,
    ) -> Result<PersonFollowing, TaskError> {
        cfg.validate()?;
        let n = cfg.size;
        let vs = cfg.view_size;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        let mut grid = Grid::new(n, n);
        grid.wall_border();
        let mg_cfg = MiniGridConfig { view_size: vs, see_through: cfg.see_through, max_steps: cfg.max_steps };
        let world = MiniGrid::new(grid, Pose::new(1, 1, 0), mg_cfg).expect("validated config");
        let k = cfg.river_lines();
        let mut env = PersonFollowing {
            cfg,
            split,
            rng,
            world,
            leader: Pose::new(2, 2, 0),
            goal: (n as i32 - 2, n as i32 - 2),
            waits: 0,
            lost: 0,
            home_unseen: 0,
            belief: BELIEF_GOAL,
            search: [(0, 0); 4],
            search_len: 0,
            search_fields: if cfg.leader_searches { vec![UNREACHABLE; 4 * n * n * 4] } else { Vec::new() },
            leader_view_pose: None,
            dynamics_only: false,
            redraws: Redraws::default(),
            episode_key: 0,
            map_key: 0,
            last_seen: None,
            age: u16::MAX,
            visible: false,
            episode: 0,
            episode_return: 0.0,
            last: TaskStep {
                reward: 0.0,
                terminated: false,
                truncated: false,
                distance: 0,
                end: End::Running,
            },
            goal_field: vec![UNREACHABLE; n * n * 4],
            layout_key: None,
            field_keys: Vec::with_capacity(FIELD_CACHE),
            field_store: vec![UNREACHABLE; FIELD_CACHE * n * n * 4],
            field_next: 0,
            world_search: PoseSearch::new(n, n),
            view_search: PoseSearch::new(vs, vs),
            ego_scratch: ViewScratch::new(vs),
            leader_scratch: ViewScratch::new(vs),
            ego_image: vec![0; vs * vs * 3],
            leader_image: vec![0; vs * vs * 3],
            plan: vec![STAY; cfg.horizon],
            plan_len: 0,
            plan_reached: false,
            lines: Vec::with_capacity(k),
            vertical: Vec::with_capacity(k),
            horizontal: Vec::with_capacity(k),
            path: Vec::with_capacity(k),
            openings: Vec::with_capacity(k),
            cell_queue: Vec::with_capacity(n * n),
            cell_seen: vec![false; n * n],
            component: Vec::with_capacity(n * n),
            candidates: Vec::with_capacity(n * n),
            reach: vec![UNREACHABLE; n * n],
        };
        if !env.try_reset(MAX_DRAWS) {
            return Err(TaskError::NoEpisode { draws: MAX_DRAWS, split });
        }
        Ok(env)
    }

    /// The configuration.
    pub fn config(&self) -> &PersonFollowingConfig {
        &self.cfg
    }

    /// Starts the next episode of this stream's split on a freshly drawn SimpleCrossing map (v1:
    /// fixed starts and goal; v2: random starts and goal, winnable only; see [`Generator`]).
    pub fn reset(&mut self) {
        // The constructor drew an episode within MAX_DRAWS, so the configuration admits them.
        assert!(self.try_reset(MAX_DRAWS), "no admissible episode in {MAX_DRAWS} draws");
    }

    fn try_reset(&mut self, draws: u32) -> bool {
        for _ in 0..draws {
            self.draw_crossing();
            self.build_crossing();
            let start = match self.cfg.generator {
                Generator::V1 => Some(self.v1_starts()),
                Generator::V2 => self.v2_starts(),
            };
            let Some((follower, leader)) = start else {
                self.redraws.no_start += 1;
                continue;
            };
            let key = episode_key(self.map_key, self.goal, follower, leader);
            if !self.split.admits(key) {
                self.redraws.other_split += 1;
                continue;
            }
            if self.cfg.generator == Generator::V2 {
                self.place(follower, leader);
                if !self.escortable() {
                    self.redraws.unwinnable += 1;
                    continue;
                }
            }
            self.episode_key = key;
            self.redraws.accepted += 1;
            self.begin(follower, leader);
            return true;
        }
        false
    }

    /// Whether some follower can escort the current episode from its start: the scripted
    /// follower that knows the leader's true pose first (quick, and enough for most episodes),
    /// else the exact search.
    fn escortable(&mut self) -> bool {
        let start = self.joint();
        let was = std::mem::replace(&mut self.dynamics_only, true);
        let mut end = End::Running;
        while end == End::Running {
            let a = scripted_true_pose(self);
            end = self.step(a).expect("scripted actions are valid").end;
        }
        let ok = end == End::Escorted || {
            self.set_joint(start);
            super::ceiling::escortable(self)
        };
        self.dynamics_only = was;
        self.set_joint(start);
        ok
    }

    /// Starts an episode on the crossing given explicitly: vertical river columns, horizontal
    /// river rows and the opening cells (one per river, as SimpleCrossing makes them).
    pub fn reset_crossing(&mut self, vertical: &[i32], horizontal: &[i32], openings: &[(i32, i32)]) {
        self.vertical.clear();
        self.vertical.extend_from_slice(vertical);
        self.horizontal.clear();
        self.horizontal.extend_from_slice(horizontal);
        self.openings.clear();
        self.openings.extend_from_slice(openings);
        self.build_crossing();
        let n = self.cfg.size as i32;
        self.set_goal((n - 2, n - 2));
        self.start_episode();
    }

    /// Starts an episode on a custom map of the configured size, with the given poses and goal.
    pub fn reset_custom(
        &mut self,
        grid: &Grid,
        follower: Pose,
        leader: Pose,
        goal: (i32, i32),
    ) -> Result<(), TaskError> {
        let n = self.cfg.size;
        if grid.width() != n || grid.height() != n {
            return Err(TaskError::LayoutSize { got: grid.width(), got_h: grid.height(), want: n });
        }
        for (who, p) in [("follower", follower), ("leader", leader)] {
            if !grid.contains(p.x, p.y) || !passable(grid, p.x, p.y) {
                return Err(TaskError::BadStart { who, x: p.x, y: p.y });
            }
        }
        self.world.grid.clone_from(grid);
        self.layout_key = None;
        self.goal = goal;
        self.load_goal_field();
        self.episode_key = episode_key(0, goal, follower, leader);
        self.begin(follower, leader);
        Ok(())
    }

    /// SimpleCrossing's river and opening draw (MiniGrid's `CrossingEnv._gen_grid`), with our
    /// generator: shuffle the candidate lines, keep `rivers` of them, then open one cell per river
    /// along a random monotone room path from the top-left room to the goal's room.
    fn draw_crossing(&mut self) {
        let n = self.cfg.size as i32;
        self.lines.clear();
        for p in (2..n - 2).step_by(2) {
            self.lines.push((true, p));
        }
        for p in (2..n - 2).step_by(2) {
            self.lines.push((false, p));
        }
        shuffle(&mut self.rng, &mut self.lines);
        self.vertical.clear();
        self.horizontal.clear();
        for &(is_vertical, p) in &self.lines[..self.cfg.rivers] {
            if is_vertical { self.vertical.push(p) } else { self.horizontal.push(p) }
        }
        self.vertical.sort_unstable();
        self.horizontal.sort_unstable();
        // true = cross a vertical river (move right), false = cross a horizontal one (move down)
        self.path.clear();
        self.path.extend(std::iter::repeat_n(true, self.vertical.len()));
        self.path.extend(std::iter::repeat_n(false, self.horizontal.len()));
        shuffle(&mut self.rng, &mut self.path);
        let limit = |v: &[i32], k: usize| -> i32 {
            if k == 0 {
                0
            } else if k <= v.len() {
                v[k - 1]
            } else {
                n - 1
            }
        };
        let (mut room_i, mut room_j) = (0usize, 0usize);
        self.openings.clear();
        for k in 0..self.path.len() {
            if self.path[k] {
                let x = limit(&self.vertical, room_i + 1);
                let y = self
                    .rng
                    .random_range(limit(&self.horizontal, room_j) + 1..limit(&self.horizontal, room_j + 1));
                room_i += 1;
                self.openings.push((x, y));
            } else {
                let x = self
                    .rng
                    .random_range(limit(&self.vertical, room_i) + 1..limit(&self.vertical, room_i + 1));
                let y = limit(&self.horizontal, room_j + 1);
                room_j += 1;
                self.openings.push((x, y));
            }
        }
    }

    /// Writes the map of `vertical`/`horizontal`/`openings` into the grid and places the goal.
    fn build_crossing(&mut self) {
        let n = self.cfg.size as i32;
        let g = &mut self.world.grid;
        g.clear();
        g.wall_border();
        for &x in &self.vertical {
            for y in 1..n - 1 {
                g.set(x, y, Some(Object::WALL));
            }
        }
        for &y in &self.horizontal {
            for x in 1..n - 1 {
                g.set(x, y, Some(Object::WALL));
            }
        }
        for &(x, y) in &self.openings {
            g.set(x, y, None);
        }
        // FNV-1a over the map's description: rivers, a separator, openings.
        let rivers =
            self.vertical.iter().copied().chain([-1]).chain(self.horizontal.iter().copied()).chain([-1]);
        let openings = self.openings.iter().flat_map(|&(x, y)| [x, y]);
        self.map_key = rivers.chain(openings).fold(FNV_OFFSET, fnv);
        if self.cfg.generator == Generator::V1 {
            self.set_goal((n - 2, n - 2));
        }
    }

    /// Puts the goal on `goal` of the built map and loads the leader's field to it (the field
    /// cache is keyed by the map and the goal).
    fn set_goal(&mut self, goal: (i32, i32)) {
        self.goal = goal;
        self.world.grid.set(goal.0, goal.1, Some(Object::of(Kind::Goal)));
        self.layout_key = Some(fnv(fnv(self.map_key, goal.0), goal.1));
        self.load_goal_field();
    }

    /// The leader's distance-to-goal field for the current map: from the cache when this map
    /// was seen recently, else by backward search (and cached, replacing round-robin).
    fn load_goal_field(&mut self) {
        let p = self.goal_field.len();
        let cached = self.layout_key.and_then(|k| self.field_keys.iter().position(|&c| c == k));
        if let Some(slot) = cached {
            self.goal_field.copy_from_slice(&self.field_store[slot * p..(slot + 1) * p]);
            return;
        }
        let grid = &self.world.grid;
        self.world_search.field_to_cell(|x, y| passable(grid, x, y), self.goal, &mut self.goal_field);
        if let Some(k) = self.layout_key {
            let slot = if self.field_keys.len() < FIELD_CACHE {
                self.field_keys.push(k);
                self.field_keys.len() - 1
            } else {
                let s = self.field_next;
                self.field_next = (s + 1) % FIELD_CACHE;
                self.field_keys[s] = k;
                s
            };
            self.field_store[slot * p..(slot + 1) * p].copy_from_slice(&self.goal_field);
        }
    }

    /// Places the agents on the built map: follower (1,1) facing right; leader (2,2) facing
    /// right, or **(fix)** the first free cell in breadth-first order from (2,2) (neighbours
    /// right, down, left, up) when a river covers it.
    fn start_episode(&mut self) {
        let (follower, leader) = self.v1_starts();
        self.episode_key = episode_key(self.map_key, self.goal, follower, leader);
        self.begin(follower, leader);
    }

    /// v1's start poses on the built map (the goal placed).
    fn v1_starts(&mut self) -> (Pose, Pose) {
        let follower = Pose::new(1, 1, 0);
        let (lx, ly) = self.first_free_cell((2, 2), (follower.x, follower.y));
        (follower, Pose::new(lx, ly, 0))
    }

    /// v2's start poses and goal on the built map: the follower on a random cell connected to
    /// (1,1) (the rooms SimpleCrossing's openings join) with a random heading; the leader on a
    /// random cell the follower sees at plan distance `1 ..= near`, random heading; the goal on a
    /// random cell of the same rooms at least `min_goal_distance` plan steps from the leader.
    /// `None` when the draw leaves no leader or goal cell.
    fn v2_starts(&mut self) -> Option<(Pose, Pose)> {
        let n = self.cfg.size as i32;
        self.connected_cells((1, 1));
        let (fx, fy) = self.component[self.rng.random_range(0..self.component.len())];
        let follower = Pose::new(fx, fy, self.rng.random_range(0..4u8));
        self.world.agent = follower;
        self.observe_ego();
        let vs = self.cfg.view_size as i32;
        let grid = &self.world.grid;
        self.world_search.cell_distances_from(|x, y| passable(grid, x, y), follower, &mut self.reach);
        self.candidates.clear();
        for &(x, y) in &self.component {
            let (vx, vy) = world_to_view(follower, self.cfg.view_size, x, y);
            let seen = (0..vs).contains(&vx)
                && (0..vs).contains(&vy)
                && self.ego_scratch.visible(vx as usize, vy as usize);
            if (x, y) != (fx, fy) && seen && self.reach[(y * n + x) as usize] <= self.cfg.near {
                self.candidates.push((x, y));
            }
        }
        if self.candidates.is_empty() {
            return None;
        }
        let (lx, ly) = self.candidates[self.rng.random_range(0..self.candidates.len())];
        let leader = Pose::new(lx, ly, self.rng.random_range(0..4u8));
        let grid = &self.world.grid;
        self.world_search.cell_distances_from(|x, y| passable(grid, x, y), leader, &mut self.reach);
        self.candidates.clear();
        for &(x, y) in &self.component {
            let d = self.reach[(y * n + x) as usize];
            if (x, y) != (fx, fy) && d != UNREACHABLE && d >= self.cfg.min_goal_distance {
                self.candidates.push((x, y));
            }
        }
        if self.candidates.is_empty() {
            return None;
        }
        let goal = self.candidates[self.rng.random_range(0..self.candidates.len())];
        self.set_goal(goal);
        Some((follower, leader))
    }

    /// The free cells connected to `from` through free cells, in breadth-first order, into
    /// `component`.
    fn connected_cells(&mut self, from: (i32, i32)) {
        let (n, grid) = (self.cfg.size as i32, &self.world.grid);
        breadth_first(
            n,
            from,
            &mut self.cell_seen,
            &mut self.component,
            |x, y| passable(grid, x, y),
            |_| false,
        );
    }

    /// **(fix)** The first free cell from `from` in breadth-first order (over all cells, walls
    /// included, as before) that is not `taken` and from which the goal can be reached: on a map
    /// with two rivers a river corner can seal a room, and a leader started there never moves.
    fn first_free_cell(&mut self, from: (i32, i32), taken: (i32, i32)) -> (i32, i32) {
        let n = self.cfg.size as i32;
        let (field, grid) = (&self.goal_field, &self.world.grid);
        let reaches =
            |(x, y): (i32, i32)| (0..4).any(|d| field[((y * n + x) * 4 + d) as usize] != UNREACHABLE);
        let free = |c: (i32, i32)| grid.get(c.0, c.1).is_none() && c != taken && reaches(c);
        let inside = |x: i32, y: i32| x > 0 && y > 0 && x < n - 1 && y < n - 1;
        breadth_first(n, from, &mut self.cell_seen, &mut self.cell_queue, inside, free)
            .unwrap_or_else(|| panic!("no free cell for the leader on a {n}x{n} map"))
    }

    /// Starts the episode with these start poses on the built map (goal placed, field loaded).
    fn begin(&mut self, follower: Pose, leader: Pose) {
        self.place(follower, leader);
        self.episode += 1;
    }

    /// Puts the agents on their start poses and clears every counter and estimate.
    fn place(&mut self, follower: Pose, leader: Pose) {
        self.world.agent = follower;
        self.world.carrying = None;
        self.world.step_count = 0;
        self.leader = leader;
        self.waits = 0;
        self.lost = 0;
        self.home_unseen = 0;
        self.leader_view_pose = None;
        self.belief = BELIEF_GOAL;
        if self.cfg.leader_searches {
            self.start_search();
        }
        self.last_seen = None;
        self.age = u16::MAX;
        self.episode_return = 0.0;
        self.observe_ego();
        self.visible = self.sees_leader();
        let d = self.distance();
        self.last =
            TaskStep { reward: 0.0, terminated: false, truncated: false, distance: d, end: End::Running };
        self.observe_leader();
    }

    /// One step with a follower action (0 left, 1 right, 2 forward, 3 stay), SPEC §2 step order.
    pub fn step(&mut self, action: u8) -> Result<TaskStep, TaskError> {
        let mg_action = match action {
            LEFT => Action::Left,
            RIGHT => Action::Right,
            FORWARD => Action::Forward,
            STAY => Action::Done,
            a => return Err(TaskError::BadAction(a)),
        };
        let r = self.cfg.rewards;
        // 1. the follower acts (a MiniGrid step)
        let before = self.world.agent;
        let mg = self.world.step(mg_action);
        let f = self.world.agent;
        let bumped = action == FORWARD
            && (f.x, f.y) != (before.x, before.y)
            && (f.x, f.y) == (self.leader.x, self.leader.y);
        self.observe_ego();
        // 2. the leader acts
        self.leader_act();
        // 3. reward from the distance after both moved
        let mut reward = mg.reward;
        if bumped {
            reward -= r.bump;
        }
        if (f.x, f.y) == (self.leader.x, self.leader.y) {
            reward -= r.share;
        }
        let d = self.distance();
        let follower_sees = self.sees_leader();
        // Who must see whom (v1/v2: the follower sees the leader; v3: the leader the follower).
        let seen = match self.cfg.witness {
            Witness::Follower => follower_sees,
            Witness::Leader => self.leader_sees_follower(),
        };
        let leader_home = (self.leader.x, self.leader.y) == self.goal;
        self.home_unseen = if leader_home && !seen { self.home_unseen + 1 } else { 0 };
        let mut terminated = mg.terminated;
        let mut truncated = mg.truncated;
        let mut end = End::Running;
        if mg.terminated {
            let on_goal = self.world.grid.get(f.x, f.y).map(|o| o.kind) == Some(Kind::Goal);
            end = if on_goal { End::FollowerGoal } else { End::FollowerLava };
        }
        if d <= self.cfg.near {
            self.lost = 0;
            if d > 0 {
                reward += r.near_bonus / (1.0 + d as f64);
            }
            if seen {
                reward += r.seen_bonus;
            }
            if leader_home && seen {
                reward += r.escort_bonus;
                terminated = true;
                end = End::Escorted;
            } else if self.cfg.end_unseen_at_goal && self.home_unseen >= self.cfg.lost_limit {
                truncated = true;
                if !terminated {
                    end = End::Unescorted;
                }
            }
        } else {
            self.lost += 1;
            let cap = (self.cfg.size * self.cfg.size * 4) as f64;
            reward -= r.far_penalty * (d as f64).min(cap);
            // A termination in the same step (the follower on the goal) keeps its reason.
            if self.lost >= self.cfg.lost_limit {
                truncated = true;
                if !terminated {
                    end = End::Lost;
                }
            } else if leader_home {
                truncated = true;
                if !terminated {
                    end = End::Unescorted;
                }
            }
        }
        if mg.truncated && end == End::Running {
            end = End::MaxSteps;
        }
        self.visible = follower_sees;
        if !self.dynamics_only {
            self.observe_leader();
        }
        self.episode_return += reward;
        self.last = TaskStep { reward, terminated, truncated, distance: d, end };
        Ok(self.last)
    }

    /// The leader's move: wait (at most `max_waits` in a row) while unseen or far (v1/v2) or
    /// while it does not see the follower (v3, [`Witness::Leader`]), else follow its shortest
    /// plan to where it believes the goal is; then a searching leader looks (v3). The plan is
    /// read off the target's distance field, cached per episode: the first of forward, left,
    /// right that lowers the distance by one.
    fn leader_act(&mut self) {
        self.leader_move();
        if self.cfg.leader_searches {
            self.update_belief();
        }
    }

    fn leader_move(&mut self) {
        let p = self.leader;
        if (p.x, p.y) == self.goal {
            return;
        }
        let wants_wait = match self.cfg.witness {
            Witness::Follower => !self.sees_leader() || self.distance() > self.cfg.near,
            Witness::Leader => !self.leader_sees_follower(),
        };
        if wants_wait && self.waits < self.cfg.max_waits {
            self.waits += 1;
            return;
        }
        self.waits = 0;
        let field =
            |q: Pose| self.belief_field()[((q.y * self.cfg.size as i32 + q.x) * 4 + q.dir as i32) as usize];
        let here = field(p);
        if here == UNREACHABLE {
            return;
        }
        let (fx, fy) = p.front();
        let fwd = Pose::new(fx, fy, p.dir);
        self.leader = if passable(&self.world.grid, fx, fy) && field(fwd) + 1 == here {
            fwd
        } else if field(p.left()) + 1 == here {
            p.left()
        } else {
            p.right()
        };
    }

    /// The distance field of the cell the leader believes the goal is on.
    fn belief_field(&self) -> &[u16] {
        if self.belief == BELIEF_GOAL {
            &self.goal_field
        } else {
            let p = self.goal_field.len();
            let k = self.belief as usize;
            &self.search_fields[k * p..(k + 1) * p]
        }
    }

    /// v3: the searching leader's list (the [`search_cells`] it can reach from its start) and
    /// their fields; it believes the goal is on the first, then looks from its start pose.
    fn start_search(&mut self) {
        let n = self.cfg.size as i32;
        let p = self.goal_field.len();
        let start = self.leader;
        self.search_len = 0;
        for cell in search_cells(n) {
            let k = self.search_len;
            let grid = &self.world.grid;
            let field = &mut self.search_fields[k * p..(k + 1) * p];
            self.world_search.field_to_cell(|x, y| passable(grid, x, y), cell, field);
            if field[((start.y * n + start.x) * 4 + start.dir as i32) as usize] != UNREACHABLE {
                self.search[k] = cell;
                self.search_len += 1;
            }
        }
        self.belief = 0;
        self.update_belief();
    }

    /// v3: what the searching leader believes after it looked from its pose: the goal once it
    /// sees the goal's cell (in its view, visible); else, standing on the cell it believed the
    /// goal was on (and seeing it empty), the next cell of its list, cyclically.
    fn update_belief(&mut self) {
        if self.belief == BELIEF_GOAL {
            return;
        }
        if self.leader_sees_cell(self.goal) {
            self.belief = BELIEF_GOAL;
            return;
        }
        let here = (self.leader.x, self.leader.y);
        for _ in 0..self.search_len {
            if self.search[self.belief as usize] != here {
                break;
            }
            self.belief = ((self.belief as usize + 1) % self.search_len) as u8;
        }
    }

    /// The cell the leader believes the goal is on (task v3's belief; the goal itself for a
    /// leader that knows it).
    pub fn leader_belief(&self) -> (i32, i32) {
        if self.belief == BELIEF_GOAL { self.goal } else { self.search[self.belief as usize] }
    }

    /// Whether the leader's belief is false now: the cell it believes the goal is on is not the
    /// goal's (always false for a leader that knows the goal, v1/v2).
    pub fn leader_belief_false(&self) -> bool {
        self.leader_belief() != self.goal
    }

    /// Makes `leader_scratch`/`leader_image` the leader's current view (generated only when its
    /// pose changed since the last one; the map is fixed within an episode).
    fn leader_look(&mut self) {
        if self.leader_view_pose != Some(self.leader) {
            self.generate_leader_view();
        }
    }

    /// Generates `leader_scratch`/`leader_image` from the leader's pose now.
    fn generate_leader_view(&mut self) {
        gen_view(
            &self.world.grid,
            self.leader,
            self.cfg.see_through,
            None,
            &mut self.leader_scratch,
            &mut self.leader_image,
        );
        self.leader_view_pose = Some(self.leader);
    }

    /// Whether `cell` is in the leader's current view and visible (the follower's perception
    /// model: same view size, same see-through setting).
    fn leader_sees_cell(&mut self, cell: (i32, i32)) -> bool {
        self.leader_look();
        let vs = self.cfg.view_size as i32;
        let (vx, vy) = world_to_view(self.leader, self.cfg.view_size, cell.0, cell.1);
        (0..vs).contains(&vx)
            && (0..vs).contains(&vy)
            && self.leader_scratch.visible(vx as usize, vy as usize)
    }

    /// Whether the leader sees the follower now (task v3's witness): the follower's cell is in
    /// the leader's view and visible, and it is not the leader's own cell (the leader looks
    /// ahead; a follower standing on its cell is not in sight) unless `leader_sees_own_cell`.
    pub fn leader_sees_follower(&mut self) -> bool {
        let f = self.world.agent;
        let shared = (f.x, f.y) == (self.leader.x, self.leader.y);
        (self.cfg.leader_sees_own_cell || !shared) && self.leader_sees_cell((f.x, f.y))
    }

    /// Plan distance from the follower's pose to the leader's cell.
    fn distance(&mut self) -> u16 {
        let grid = &self.world.grid;
        self.world_search.distance_to_cell(
            |x, y| passable(grid, x, y),
            self.world.agent,
            (self.leader.x, self.leader.y),
        )
    }

    fn observe_ego(&mut self) {
        let w = &self.world;
        gen_view(
            &w.grid,
            w.agent,
            self.cfg.see_through,
            w.carrying,
            &mut self.ego_scratch,
            &mut self.ego_image,
        );
    }

    /// Whether the leader's cell is in the follower's current view and visible.
    fn sees_leader(&self) -> bool {
        let vs = self.cfg.view_size as i32;
        let (vx, vy) = world_to_view(self.world.agent, self.cfg.view_size, self.leader.x, self.leader.y);
        (0..vs).contains(&vx) && (0..vs).contains(&vy) && self.ego_scratch.visible(vx as usize, vy as usize)
    }

    /// Refreshes the leader's view, the follower's estimate of the leader and the local plan.
    fn observe_leader(&mut self) {
        self.generate_leader_view();
        if self.visible {
            self.last_seen = Some(self.leader);
            self.age = 0;
        } else if self.last_seen.is_some() {
            self.age = self.age.saturating_add(1).min(u16::MAX - 1);
        }
        let est = self.leader_estimate();
        self.plan_len = 0;
        self.plan_reached = false;
        if !est.known {
            self.plan.fill(STAY);
            return;
        }
        let vs = self.cfg.view_size;
        let start = Pose::new(vs as i32 / 2, vs as i32 - 1, 3);
        let target = Pose::new(est.vx as i32, est.vy as i32, (3 + est.heading) & 3);
        let img = &self.ego_image;
        let (n, reached) = self.view_search.plan_to_pose(
            |x, y| (x, y) == (start.x, start.y) || view_passable(img, vs, x, y),
            start,
            target,
            &mut self.plan,
        );
        self.plan_len = n;
        self.plan_reached = reached;
    }

    /// The follower's estimate of the leader's relative pose. Odometry is exact in a gridworld, so
    /// the last seen global pose is re-expressed in the follower's current frame.
    pub fn leader_estimate(&self) -> LeaderEstimate {
        match self.last_seen {
            None => LeaderEstimate { known: false, visible: false, vx: 0, vy: 0, heading: 0, age: u16::MAX },
            Some(l) => {
                let (vx, vy) = world_to_view(self.world.agent, self.cfg.view_size, l.x, l.y);
                LeaderEstimate {
                    known: true,
                    visible: self.visible,
                    vx: vx as i16,
                    vy: vy as i16,
                    heading: (l.dir + 4 - self.world.agent.dir) & 3,
                    age: self.age,
                }
            }
        }
    }

    /// The leader's last seen global pose (what [`PersonFollowing::leader_estimate`] carries by
    /// odometry), for the scripted followers.
    pub(super) fn last_seen_pose(&self) -> Option<Pose> {
        self.last_seen
    }

    /// The follower's view, leader removed (`[vx][vy][c]`, `vs × vs × 3`).
    pub fn ego_image(&self) -> &[u8] {
        &self.ego_image
    }

    /// The privileged view from the leader's pose with the follower's perception model.
    pub fn leader_image(&self) -> &[u8] {
        &self.leader_image
    }

    /// The local planner's action sequence (length H, padded with stay).
    pub fn plan(&self) -> &[u8] {
        &self.plan
    }

    /// Real actions in the plan, and whether it reaches the leader's estimated pose.
    pub fn plan_info(&self) -> (usize, bool) {
        (self.plan_len, self.plan_reached)
    }

    /// The follower's pose.
    pub fn follower(&self) -> Pose {
        self.world.agent
    }

    /// The leader's true pose (privileged).
    pub fn leader(&self) -> Pose {
        self.leader
    }

    /// The goal cell.
    pub fn goal(&self) -> (i32, i32) {
        self.goal
    }

    /// The map.
    pub fn grid(&self) -> &Grid {
        &self.world.grid
    }

    /// Steps taken this episode.
    pub fn step_count(&self) -> u32 {
        self.world.step_count
    }

    /// Episodes started by this stream (1 after construction).
    pub fn episode(&self) -> u64 {
        self.episode
    }

    /// Sum of rewards so far this episode.
    pub fn episode_return(&self) -> f64 {
        self.episode_return
    }

    /// The last step's outcome (the reset's, with reward 0, right after a reset).
    pub fn last_step(&self) -> TaskStep {
        self.last
    }

    /// The visibility mask of the follower's current view.
    pub fn ego_scratch(&self) -> &ViewScratch {
        &self.ego_scratch
    }

    /// Far steps in a row so far.
    pub fn lost_counter(&self) -> u32 {
        self.lost
    }

    /// The split this stream draws from.
    pub fn split(&self) -> Split {
        self.split
    }

    /// The current episode's key (its map, goal and start poses; see [`super::split`]).
    pub fn episode_key(&self) -> u64 {
        self.episode_key
    }

    /// What this stream's resets drew and threw away so far.
    pub fn redraws(&self) -> Redraws {
        self.redraws
    }

    /// The state the dynamics depend on ([`JointState`]).
    pub fn joint(&self) -> JointState {
        JointState {
            follower: self.world.agent,
            leader: self.leader,
            waits: self.waits,
            lost: self.lost,
            home_unseen: self.home_unseen,
            step: self.world.step_count,
            belief: self.belief,
        }
    }

    /// Puts the episode into `state` (same map and goal), for searches that branch on actions.
    /// What the follower observes is refreshed on the next step, not here.
    pub fn set_joint(&mut self, state: JointState) {
        self.world.agent = state.follower;
        self.world.step_count = state.step;
        self.leader = state.leader;
        self.waits = state.waits;
        self.lost = state.lost;
        self.home_unseen = state.home_unseen;
        self.belief = state.belief;
    }

    /// Whether steps skip what only observations need (the leader's view, the estimate, the
    /// local plan); the dynamics are the same either way.
    pub fn set_dynamics_only(&mut self, on: bool) {
        self.dynamics_only = on;
    }

    /// Whether steps are dynamics-only ([`PersonFollowing::set_dynamics_only`]).
    pub fn dynamics_only(&self) -> bool {
        self.dynamics_only
    }

    /// The leader's plan distance to the goal from its current pose (privileged).
    pub fn leader_to_goal(&self) -> u16 {
        let p = self.leader;
        self.goal_field[((p.y * self.cfg.size as i32 + p.x) * 4 + p.dir as i32) as usize]
    }
}

/// Fisher–Yates shuffle with our generator (no allocation).
fn shuffle<T>(rng: &mut ChaCha8Rng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}

/// A scripted follower for demos and baselines. It uses the map (privileged) and its estimate
/// of the leader: among left, right, forward and stay it takes the action whose resulting pose
/// is closest, in plan distance, to the leader's last seen cell (distance 1 counts as 0: it keeps
/// a cell of room), preferring forward, then turns, then stay. Never seen: it turns right.
/// The ceiling's scripted follower (b): what the follower observes of the leader.
pub fn scripted_follower(env: &mut PersonFollowing) -> u8 {
    match env.last_seen {
        Some(target) => towards(env, (target.x, target.y)),
        None => RIGHT,
    }
}

/// The ceiling's scripted follower (a): [`scripted_follower`]'s rule towards the leader's true
/// cell, every step.
pub fn scripted_true_pose(env: &mut PersonFollowing) -> u8 {
    let l = env.leader;
    towards(env, (l.x, l.y))
}

/// The ceiling's scripted follower (c), which knows nothing of the leader: it reads only its own
/// view (leader removed) and explores, forward while the cell ahead is empty or floor (it never
/// steps on the goal, which would end the episode), else it turns right.
pub fn scripted_blind(env: &mut PersonFollowing) -> u8 {
    let vs = env.cfg.view_size;
    let ahead = (vs / 2 * vs + vs - 2) * 3;
    match Kind::from_id(env.ego_image[ahead]) {
        Some(Kind::Empty | Kind::Floor) => FORWARD,
        _ => RIGHT,
    }
}

/// The ceiling's memoryless reactive follower (d): acts on its current observation only (its view
/// and the leader's view cell when the leader is in it), without the map or any memory; the rule
/// is [`reactive_action`]'s.
pub fn scripted_reactive(env: &mut PersonFollowing) -> u8 {
    let e = env.leader_estimate();
    let leader = e.visible.then_some(LeaderInView { vx: e.vx as i32, vy: e.vy as i32, heading: e.heading });
    reactive_action(&env.ego_image, env.cfg.view_size, leader, &mut env.view_search)
}

/// [`towards`] on the cells other than the goal (the follower stepping on it ends the episode),
/// and onto `target` itself (distance 1 does not count as 0).
pub(super) fn towards_off_goal(env: &mut PersonFollowing, target: (i32, i32)) -> u8 {
    let f = env.world.agent;
    let goal = env.goal;
    let grid = &env.world.grid;
    let enters = |x: i32, y: i32| passable(grid, x, y) && (x, y) != goal;
    let (fx, fy) = f.front();
    let forward = if enters(fx, fy) { Pose::new(fx, fy, f.dir) } else { f };
    let mut best = (u16::MAX, STAY);
    for (pose, a) in [(forward, FORWARD), (f.left(), LEFT), (f.right(), RIGHT), (f, STAY)] {
        let d = env.world_search.distance_to_cell(enters, pose, target);
        if d < best.0 {
            best = (d, a);
        }
    }
    best.1
}

/// Where the leader would stand after `moves` moves of its plan from `from` to the cell it now
/// believes the goal is on (no waits; it stops on that cell).
pub(super) fn leader_ahead(env: &PersonFollowing, from: Pose, moves: usize) -> Pose {
    let n = env.cfg.size as i32;
    let field = env.belief_field();
    let at = |q: Pose| field[((q.y * n + q.x) * 4 + q.dir as i32) as usize];
    let mut p = from;
    for _ in 0..moves {
        let here = at(p);
        if here == 0 || here == UNREACHABLE {
            break;
        }
        let (fx, fy) = p.front();
        let fwd = Pose::new(fx, fy, p.dir);
        p = if passable(&env.world.grid, fx, fy) && at(fwd) + 1 == here {
            fwd
        } else if at(p.left()) + 1 == here {
            p.left()
        } else {
            p.right()
        };
    }
    p
}

/// Whether a task agent may stand on `(x, y)` and it is not the goal.
pub(super) fn free_off_goal(env: &PersonFollowing, x: i32, y: i32) -> bool {
    env.world.grid.contains(x, y) && passable(&env.world.grid, x, y) && (x, y) != env.goal
}

/// The action whose resulting pose is closest, in plan distance, to `target` (distance 1 counts
/// as 0), preferring forward, then left, right, stay.
fn towards(env: &mut PersonFollowing, target: (i32, i32)) -> u8 {
    let f = env.world.agent;
    let (fx, fy) = f.front();
    let forward = if passable(&env.world.grid, fx, fy) { Pose::new(fx, fy, f.dir) } else { f };
    let mut best = (u16::MAX, STAY);
    for (pose, a) in [(forward, FORWARD), (f.left(), LEFT), (f.right(), RIGHT), (f, STAY)] {
        let grid = &env.world.grid;
        let d = env.world_search.distance_to_cell(|x, y| passable(grid, x, y), pose, target);
        let score = d.max(1);
        if score < best.0 {
            best = (score, a);
        }
    }
    best.1
}

/// Breadth-first search over the 4-neighbours on an `n`×`n` map from `from`, entering the cells
/// `enters(x, y)` admits: every cell reached goes into `order` (in visit order) and is marked in
/// `seen`; the first dequeued cell for which `stop` holds is returned (and the search ends).
fn breadth_first(
    n: i32,
    from: (i32, i32),
    seen: &mut [bool],
    order: &mut Vec<(i32, i32)>,
    enters: impl Fn(i32, i32) -> bool,
    stop: impl Fn((i32, i32)) -> bool,
) -> Option<(i32, i32)> {
    seen.fill(false);
    order.clear();
    order.push(from);
    seen[(from.1 * n + from.0) as usize] = true;
    let mut head = 0;
    while head < order.len() {
        let c = order[head];
        head += 1;
        if stop(c) {
            return Some(c);
        }
        for (dx, dy) in [(1, 0), (0, 1), (-1, 0), (0, -1)] {
            let (x, y) = (c.0 + dx, c.1 + dy);
            if enters(x, y) && !seen[(y * n + x) as usize] {
                seen[(y * n + x) as usize] = true;
                order.push((x, y));
            }
        }
    }
    None
}
