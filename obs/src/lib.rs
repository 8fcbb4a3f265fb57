//! The observation record: what one step of the person-following task shows, as a struct of
//! arrays with named columns, one row per observation.
//!
//! It is defined once, here, and every stage speaks it: the batched environment writes its rows
//! (`gridworld::task::BatchEnv`), an experience batch carries them on the wire
//! (`proto::ExperienceBatch::obs`, whose byte layout is these fields in order), the learner's
//! replay stores them, the offline rollouts collect them, and the models turn them into tensors.
//! Rows move between stages with one routine, [`Observations::copy_rows_from`], whose source is
//! an [`ObservationsView`]: the record's columns borrowed, either from an owned record
//! ([`Observations::view`]) or straight from an encoded message (`proto::parse_experience`), so the
//! learner copies a received batch's rows into its replay without decoding them first. Adding a
//! column means the two structs, that routine and [`ObservationsView::to_owned`] (which
//! destructure them, so the compiler points at them), the view's parser in `proto::codec`, and the
//! wire validation in `proto::validate::observations` (the wire encoding is derived).
//!
//! The crate depends on nothing but `wincode` (for the wire layout) and `bytemuck` (typed slices
//! as their bytes), so the simulation, the wire format and the models can all share it without
//! depending on each other.

use wincode::{SchemaRead, SchemaWrite};

pub mod column;
pub use column::{Le, Scalar};

/// MiniGrid object types (`OBJECT_TO_IDX`, ids 0..=10): an image's object channel is below this.
pub const NUM_KINDS: usize = 11;
/// MiniGrid colours (`COLOR_TO_IDX`): an image's colour channel is below this.
pub const NUM_COLOURS: usize = 6;
/// MiniGrid door states (open, closed, locked): an image's state channel is below this.
pub const NUM_STATES: usize = 3;
/// Directions (and relative headings): below this.
pub const NUM_DIRECTIONS: usize = 4;
/// Follower actions (left, right, forward, stay): an action code is below this.
pub const NUM_ACTIONS: usize = 4;

/// Flag bits of [`Observations::flags`], one byte per observation.
pub mod flags {
    /// Arriving at this observation ended the episode by termination (a real end: no bootstrap).
    pub const TERMINATED: u8 = 1;
    /// Arriving at this observation ended the episode by truncation (time or loss limit: bootstrap).
    pub const TRUNCATED: u8 = 2;
    /// This observation starts a new episode; the tuple into it is not a real one.
    pub const IS_FIRST: u8 = 4;
    /// The leader is visible in the follower's view at this observation.
    pub const VISIBLE: u8 = 8;
    /// The leader has been seen at least once this episode (the leader estimate means something).
    pub const KNOWN: u8 = 16;
    /// The row's [`Observations::belief`] holds the actor's decision-time beliefs (b_0, b̂).
    pub const BELIEFS: u8 = 32;
    /// Every defined bit; any other bit set makes a record invalid.
    pub const ALL: u8 = 63;
}

/// Why an episode ended: the one table of end reasons (SPEC §2). Its code is the `u8` in
/// [`Observations::end`], in an episode summary on the wire and in a run's records; its name is
/// what CSV files, JSON and logs write. SPEC §2 (amended): every ending but the time limit is
/// terminal, so a consumer asks [`End::is_terminal`] and never reads `TRUNCATED` for it.
#[repr(u8)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum End {
    /// The episode goes on (every observation but an episode's last).
    #[default]
    Running = 0,
    /// The leader reached the goal while the close follower saw it.
    Escorted = 1,
    /// The follower was far for `lost_limit` steps in a row (reported `truncated`, as the
    /// predecessor labels it, but nothing continues after it: terminal).
    Lost = 2,
    /// The leader reached the goal while the follower was far (`truncated`, terminal as `Lost`).
    Unescorted = 3,
    /// The follower itself stepped on the goal (MiniGrid rule).
    FollowerGoal = 4,
    /// The follower stepped into lava (MiniGrid rule).
    FollowerLava = 5,
    /// `max_steps` reached: the only ending that bootstraps.
    MaxSteps = 6,
}

impl End {
    /// Every value, in code order (`ALL[c].code() == c`).
    pub const ALL: [End; 7] = [
        End::Running,
        End::Escorted,
        End::Lost,
        End::Unescorted,
        End::FollowerGoal,
        End::FollowerLava,
        End::MaxSteps,
    ];

    /// The ways an episode ends: every value but `Running`.
    pub const ENDINGS: [End; 6] =
        [End::Escorted, End::Lost, End::Unescorted, End::FollowerGoal, End::FollowerLava, End::MaxSteps];

    /// Its code in a record or on the wire.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The value of `code`, if it is one.
    pub fn from_code(code: u8) -> Option<End> {
        End::ALL.get(code as usize).copied()
    }

    /// Its name in files, JSON and logs: `running`, `escorted`, `lost`, `unescorted`,
    /// `follower_goal`, `follower_lava`, `max_steps`.
    pub const fn name(self) -> &'static str {
        match self {
            End::Running => "running",
            End::Escorted => "escorted",
            End::Lost => "lost",
            End::Unescorted => "unescorted",
            End::FollowerGoal => "follower_goal",
            End::FollowerLava => "follower_lava",
            End::MaxSteps => "max_steps",
        }
    }

    /// What it means, for a person reading a log or a terminal.
    pub const fn describe(self) -> &'static str {
        match self {
            End::Running => "running",
            End::Escorted => "escorted the leader to the goal",
            End::Lost => "lost the leader",
            End::Unescorted => "the leader arrived alone",
            End::FollowerGoal => "follower stepped on the goal",
            End::FollowerLava => "follower stepped into lava",
            End::MaxSteps => "step limit",
        }
    }

    /// Whether arriving at an observation with this end finished the episode for good (no
    /// bootstrap in a TD target): every ending except the time limit.
    pub const fn is_terminal(self) -> bool {
        !matches!(self, End::Running | End::MaxSteps)
    }

    /// Whether a code's end is terminal ([`End::is_terminal`]; an unknown code is not).
    pub fn code_is_terminal(code: u8) -> bool {
        End::from_code(code).is_some_and(End::is_terminal)
    }
}

impl std::fmt::Display for End {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name or code that is no [`End`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownEnd(pub String);

impl std::fmt::Display for UnknownEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = End::ALL.iter().map(|e| e.name()).collect();
        write!(f, "unknown end reason {:?}: want one of {} (or its code 0..=6)", self.0, names.join(", "))
    }
}

impl std::error::Error for UnknownEnd {}

impl std::str::FromStr for End {
    type Err = UnknownEnd;

    /// A name ([`End::name`]) or, as older `returns.csv` files wrote it, a code.
    fn from_str(s: &str) -> Result<End, UnknownEnd> {
        let by_name = End::ALL.into_iter().find(|e| e.name() == s);
        by_name.or_else(|| s.parse().ok().and_then(End::from_code)).ok_or_else(|| UnknownEnd(s.to_owned()))
    }
}

/// Bits of an episode id above the stream's episode number: id = stream << 40 | episode.
pub const EPISODE_BITS: u32 = 40;

/// The id of episode `number` (1-based) of stream `stream`: unique within one batched environment.
pub fn episode_id(stream: usize, number: u64) -> u64 {
    ((stream as u64) << EPISODE_BITS) | number
}

/// The leader's pose relative to the follower, as the follower estimates it (SPEC §2), one row
/// per observation. Visibility is [`flags::VISIBLE`].
#[derive(Clone, Debug, Default, PartialEq, Eq, SchemaWrite, SchemaRead)]
pub struct RelativePose {
    /// Leader's view column (odometry-carried when not visible; may leave the view).
    pub vx: Vec<i16>,
    /// Leader's view row (the follower sits at (vs/2, vs − 1) facing view-up).
    pub vy: Vec<i16>,
    /// Leader's heading relative to the follower's, 0..4.
    pub heading: Vec<u8>,
    /// Steps since the leader was last seen (0 while visible, `u16::MAX` = never seen).
    pub age: Vec<u16>,
}

/// Rows of observations, struct-of-arrays. Images are `[row][vs][vs][3]` MiniGrid (object,
/// colour, state) triples; plans `[row][H]`; poses `[row][3]`.
#[derive(Clone, Debug, Default, PartialEq, SchemaWrite, SchemaRead)]
pub struct Observations {
    /// vs, side of the egocentric view.
    pub view_size: u8,
    /// H, length of the local planner's plan.
    pub horizon: u8,
    /// Episode id of each row ([`episode_id`]); changes exactly at [`flags::IS_FIRST`].
    pub episode: Vec<u64>,
    /// `[n, vs, vs, 3]` follower's view, leader removed.
    pub ego_image: Vec<u8>,
    /// `[n]` follower's global direction, 0..4.
    pub direction: Vec<u8>,
    /// `[n]` reward of arriving at the observation.
    pub reward: Vec<f32>,
    /// `[n]` bits of [`flags`].
    pub flags: Vec<u8>,
    /// `[n]` why arriving at the observation ended the episode ([`End`] codes; `Running` while
    /// it goes on; [`Observations::end_of`] reads one).
    pub end: Vec<u8>,
    /// `[n]` the leader's estimated relative pose.
    pub leader: RelativePose,
    /// `[n, H]` local planner's follower actions, 0..4 (padded with stay).
    pub plan: Vec<u8>,
    /// `[n, vs, vs, 3]` privileged: the leader's view, follower removed.
    pub leader_image: Vec<u8>,
    /// `[n, 3]` privileged: leader pose (x, y, dir).
    pub leader_pose: Vec<i32>,
    /// Width D of a row of [`Observations::belief`] (0: the record carries no beliefs).
    pub belief_dim: u16,
    /// `[n, D]` the actor's decision-time beliefs of the row, b_0 then b̂ flattened (`D` = 2·N·K),
    /// valid where [`flags::BELIEFS`] is set: with frozen models these are exactly the DQN's
    /// belief input, so the learner never recomputes them (SPEC §7).
    pub belief: Vec<f32>,
}

impl Observations {
    /// `rows` all-zero rows (episode 0, no flags) for views of side `view_size` and plans of
    /// `horizon` actions.
    pub fn zeroed(rows: usize, view_size: usize, horizon: usize) -> Observations {
        Observations::zeroed_with_beliefs(rows, view_size, horizon, 0)
    }

    /// [`Observations::zeroed`] with room for beliefs of width `belief_dim` per row.
    pub fn zeroed_with_beliefs(
        rows: usize,
        view_size: usize,
        horizon: usize,
        belief_dim: usize,
    ) -> Observations {
        let img = view_size * view_size * 3;
        Observations {
            view_size: view_size as u8,
            horizon: horizon as u8,
            episode: vec![0; rows],
            ego_image: vec![0; rows * img],
            direction: vec![0; rows],
            reward: vec![0.0; rows],
            flags: vec![0; rows],
            end: vec![0; rows],
            leader: RelativePose {
                vx: vec![0; rows],
                vy: vec![0; rows],
                heading: vec![0; rows],
                age: vec![0; rows],
            },
            plan: vec![0; rows * horizon],
            leader_image: vec![0; rows * img],
            leader_pose: vec![0; rows * 3],
            belief_dim: belief_dim as u16,
            belief: vec![0.0; rows * belief_dim],
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.view().len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.view().is_empty()
    }

    /// Bytes in one view image, vs·vs·3.
    pub fn image_len(&self) -> usize {
        self.view().image_len()
    }

    /// Cells in one view, vs·vs.
    pub fn cells(&self) -> usize {
        let vs = self.view_size as usize;
        vs * vs
    }

    /// Copies row `i` of `src` into row `dst` of `self` (see [`Observations::copy_rows`]).
    pub fn copy_row(&mut self, dst: usize, src: &Observations, i: usize) {
        self.copy_rows(dst, src, i, 1);
    }

    /// Copies rows `i..i + n` of `src` into rows `dst..dst + n` of `self` (see
    /// [`Observations::copy_rows_from`]).
    pub fn copy_rows(&mut self, dst: usize, src: &Observations, i: usize, n: usize) {
        self.copy_rows_from(dst, &src.view(), i, n);
    }

    /// Copies rows `i..i + n` of `src` into rows `dst..dst + n` of `self`, one slice copy per
    /// column: the one way rows move between stages. Both must have the same view size and
    /// horizon, and the same belief width unless `src` carries no beliefs (then the destination
    /// rows' beliefs are zeroed: an environment's rows get theirs from the actor's decision).
    pub fn copy_rows_from(&mut self, dst: usize, src: &ObservationsView<'_>, i: usize, n: usize) {
        assert_eq!((self.view_size, self.horizon), (src.view_size, src.horizon), "row shapes differ");
        assert!(
            src.belief_dim == self.belief_dim || src.belief_dim == 0,
            "belief widths differ: {} into {}",
            src.belief_dim,
            self.belief_dim
        );
        let (img, h, bd) = (self.image_len(), self.horizon as usize, self.belief_dim as usize);
        // Destructured so that a new column fails to compile here until it is copied.
        let Observations {
            view_size: _,
            horizon: _,
            episode,
            ego_image,
            direction,
            reward,
            flags,
            end,
            leader: RelativePose { vx, vy, heading, age },
            plan,
            leader_image,
            leader_pose,
            belief_dim: _,
            belief,
        } = self;
        let (d, r) = (dst..dst + n, i..i + n);
        let wide = |w: usize| (dst * w..(dst + n) * w, i * w..(i + n) * w);
        src.episode.slice(r.clone()).copy_to(&mut episode[d.clone()]);
        direction[d.clone()].copy_from_slice(&src.direction[r.clone()]);
        src.reward.slice(r.clone()).copy_to(&mut reward[d.clone()]);
        flags[d.clone()].copy_from_slice(&src.flags[r.clone()]);
        end[d.clone()].copy_from_slice(&src.end[r.clone()]);
        src.leader.vx.slice(r.clone()).copy_to(&mut vx[d.clone()]);
        src.leader.vy.slice(r.clone()).copy_to(&mut vy[d.clone()]);
        heading[d.clone()].copy_from_slice(&src.leader.heading[r.clone()]);
        src.leader.age.slice(r).copy_to(&mut age[d]);
        let (d, r) = wide(img);
        ego_image[d.clone()].copy_from_slice(&src.ego_image[r.clone()]);
        leader_image[d].copy_from_slice(&src.leader_image[r]);
        let (d, r) = wide(h);
        plan[d].copy_from_slice(&src.plan[r]);
        let (d, r) = wide(3);
        src.leader_pose.slice(r).copy_to(&mut leader_pose[d]);
        let (d, r) = wide(bd);
        if src.belief_dim == 0 {
            belief[d].fill(0.0);
        } else {
            src.belief.slice(r).copy_to(&mut belief[d]);
        }
    }

    /// The record's columns borrowed (no copy).
    pub fn view(&self) -> ObservationsView<'_> {
        let RelativePose { vx, vy, heading, age } = &self.leader;
        ObservationsView {
            view_size: self.view_size,
            horizon: self.horizon,
            episode: Le::of(&self.episode),
            ego_image: &self.ego_image,
            direction: &self.direction,
            reward: Le::of(&self.reward),
            flags: &self.flags,
            end: &self.end,
            leader: PoseView { vx: Le::of(vx), vy: Le::of(vy), heading, age: Le::of(age) },
            plan: &self.plan,
            leader_image: &self.leader_image,
            leader_pose: Le::of(&self.leader_pose),
            belief_dim: self.belief_dim,
            belief: Le::of(&self.belief),
        }
    }

    /// The rows `idx` of `self`, in that order, as a new record.
    pub fn gather(&self, idx: &[usize]) -> Observations {
        let mut out = self.zeroed_like(idx.len());
        for (dst, &i) in idx.iter().enumerate() {
            out.copy_row(dst, self, i);
        }
        out
    }

    /// `self`'s rows followed by `other`'s.
    pub fn concat(&self, other: &Observations) -> Observations {
        let mut out = self.zeroed_like(self.len() + other.len());
        for i in 0..self.len() {
            out.copy_row(i, self, i);
        }
        for i in 0..other.len() {
            out.copy_row(self.len() + i, other, i);
        }
        out
    }

    /// `rows` all-zero rows shaped as `self`'s (view size, horizon, belief width).
    pub fn zeroed_like(&self, rows: usize) -> Observations {
        Observations::zeroed_with_beliefs(
            rows,
            self.view_size as usize,
            self.horizon as usize,
            self.belief_dim as usize,
        )
    }

    /// Row `i`'s beliefs (empty when the record carries none).
    pub fn belief_row(&self, i: usize) -> &[f32] {
        let d = self.belief_dim as usize;
        &self.belief[i * d..(i + 1) * d]
    }

    /// Whether `bit` (one of [`flags`]) is set in row `i`.
    pub fn flag(&self, i: usize, bit: u8) -> bool {
        self.flags[i] & bit != 0
    }

    /// Why arriving at row `i` ended the episode. Panics on a code that is no [`End`]: records
    /// are written by the env or checked by `proto::validate`, which rejects such codes.
    pub fn end_of(&self, i: usize) -> End {
        End::from_code(self.end[i]).unwrap_or_else(|| panic!("row {i}: end code {} is no End", self.end[i]))
    }

    /// Object ids (channel 0) of a `[n, vs, vs, 3]` image column, `[n, vs, vs]`.
    pub fn object_ids(image: &[u8]) -> impl ExactSizeIterator<Item = u8> + '_ {
        image.chunks_exact(3).map(|c| c[0])
    }
}

/// [`RelativePose`]'s columns, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct PoseView<'a> {
    pub vx: Le<'a, i16>,
    pub vy: Le<'a, i16>,
    pub heading: &'a [u8],
    pub age: Le<'a, u16>,
}

/// An [`Observations`] record's columns borrowed, field for field: from an owned record
/// ([`Observations::view`]) or from an encoded message where it lies (wider scalars as
/// little-endian bytes at any alignment, [`Le`]). Rows are copied out of it with
/// [`Observations::copy_rows_from`]. Nothing here checks that the columns' lengths agree: a view
/// parsed from the network is validated (`proto::validate::observations`) before anyone reads it.
#[derive(Clone, Copy, Debug)]
pub struct ObservationsView<'a> {
    pub view_size: u8,
    pub horizon: u8,
    pub episode: Le<'a, u64>,
    pub ego_image: &'a [u8],
    pub direction: &'a [u8],
    pub reward: Le<'a, f32>,
    pub flags: &'a [u8],
    pub end: &'a [u8],
    pub leader: PoseView<'a>,
    pub plan: &'a [u8],
    pub leader_image: &'a [u8],
    pub leader_pose: Le<'a, i32>,
    pub belief_dim: u16,
    pub belief: Le<'a, f32>,
}

impl ObservationsView<'_> {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.flags.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.flags.is_empty()
    }

    /// Bytes in one view image, vs·vs·3.
    pub fn image_len(&self) -> usize {
        let vs = self.view_size as usize;
        vs * vs * 3
    }

    /// Whether `bit` (one of [`flags`]) is set in row `i`.
    pub fn flag(&self, i: usize, bit: u8) -> bool {
        self.flags[i] & bit != 0
    }

    /// The columns copied into an owned record, as they are (whatever their lengths).
    pub fn to_owned(&self) -> Observations {
        // Destructured so that a new column fails to compile here until it is copied.
        let ObservationsView {
            view_size,
            horizon,
            episode,
            ego_image,
            direction,
            reward,
            flags,
            end,
            leader: PoseView { vx, vy, heading, age },
            plan,
            leader_image,
            leader_pose,
            belief_dim,
            belief,
        } = *self;
        Observations {
            view_size,
            horizon,
            episode: episode.to_vec(),
            ego_image: ego_image.to_vec(),
            direction: direction.to_vec(),
            reward: reward.to_vec(),
            flags: flags.to_vec(),
            end: end.to_vec(),
            leader: RelativePose {
                vx: vx.to_vec(),
                vy: vy.to_vec(),
                heading: heading.to_vec(),
                age: age.to_vec(),
            },
            plan: plan.to_vec(),
            leader_image: leader_image.to_vec(),
            leader_pose: leader_pose.to_vec(),
            belief_dim,
            belief: belief.to_vec(),
        }
    }
}

/// Experience tuples (s, a, r, s', terminated), struct-of-arrays: the offline rollouts, the
/// replay's ring and its samples. Row i of `s` and row i of `next` are one tuple.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tuples {
    /// The observations the actions were taken at.
    pub s: Observations,
    /// The observations they led to.
    pub next: Observations,
    /// `[n]` action taken at s, 0..4.
    pub action: Vec<u8>,
    /// `[n]` reward of arriving at s'.
    pub reward: Vec<f32>,
    /// `[n]` whether arriving at s' ended the episode for good (no bootstrap): every ending
    /// but the time limit ([`End::is_terminal`] of s'’s end code).
    pub terminated: Vec<bool>,
}

impl Tuples {
    /// `rows` all-zero tuples.
    pub fn zeroed(rows: usize, view_size: usize, horizon: usize) -> Tuples {
        Tuples::zeroed_with_beliefs(rows, view_size, horizon, 0)
    }

    /// [`Tuples::zeroed`] with room for beliefs of width `belief_dim` on both sides.
    pub fn zeroed_with_beliefs(rows: usize, view_size: usize, horizon: usize, belief_dim: usize) -> Tuples {
        Tuples {
            s: Observations::zeroed_with_beliefs(rows, view_size, horizon, belief_dim),
            next: Observations::zeroed_with_beliefs(rows, view_size, horizon, belief_dim),
            action: vec![0; rows],
            reward: vec![0.0; rows],
            terminated: vec![false; rows],
        }
    }

    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// Writes tuples `dst..dst + n` from the consecutive rows `i..=i + n` of `obs` (tuple k is
    /// row i + k → row i + k + 1) and the `n` actions between them, a few slice copies per column.
    pub fn set_run(&mut self, dst: usize, obs: &Observations, i: usize, actions: &[u8]) {
        let n = actions.len();
        self.s.copy_rows(dst, obs, i, n);
        self.next.copy_rows(dst, obs, i + 1, n);
        self.action[dst..dst + n].copy_from_slice(actions);
        self.reward[dst..dst + n].copy_from_slice(&obs.reward[i + 1..i + 1 + n]);
        for (t, &e) in self.terminated[dst..dst + n].iter_mut().zip(&obs.end[i + 1..i + 1 + n]) {
            *t = End::code_is_terminal(e);
        }
    }

    /// The tuples `idx`, in that order.
    pub fn gather(&self, idx: &[usize]) -> Tuples {
        Tuples {
            s: self.s.gather(idx),
            next: self.next.gather(idx),
            action: idx.iter().map(|&i| self.action[i]).collect(),
            reward: idx.iter().map(|&i| self.reward[i]).collect(),
            terminated: idx.iter().map(|&i| self.terminated[i]).collect(),
        }
    }
}

/// Experience tuples as pairs of rows of one observation record (how the replay's ring holds
/// them: each observation stored once): tuple k goes from row `s[k]` to row `next[k]` by
/// `action[k]`, and its reward and termination are the arrival's, row `next[k]`'s, as in
/// [`Tuples::set_run`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Pairs {
    /// Row of each tuple's s.
    pub s: Vec<usize>,
    /// Row of each tuple's s'.
    pub next: Vec<usize>,
    /// `[n]` action taken at s, 0..4.
    pub action: Vec<u8>,
}

impl Pairs {
    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// `[n]` reward of arriving at each s'.
    pub fn reward(&self, rows: &Observations) -> Vec<f32> {
        self.next.iter().map(|&j| rows.reward[j]).collect()
    }

    /// `[n]` whether arriving at each s' ended the episode for good ([`End::is_terminal`]).
    pub fn terminated(&self, rows: &Observations) -> Vec<bool> {
        self.next.iter().map(|&j| End::code_is_terminal(rows.end[j])).collect()
    }

    /// The tuples as their own record, rows gathered from `rows`.
    pub fn gather(&self, rows: &Observations) -> Tuples {
        Tuples {
            s: rows.gather(&self.s),
            next: rows.gather(&self.next),
            action: self.action.clone(),
            reward: self.reward(rows),
            terminated: self.terminated(rows),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record whose every element is distinct per row, so a mis-copied column shows.
    fn numbered(rows: usize, vs: usize, h: usize) -> Observations {
        let mut o = Observations::zeroed(rows, vs, h);
        for r in 0..rows {
            let x = r as u8 + 1;
            o.episode[r] = 100 + r as u64;
            o.ego_image[r * vs * vs * 3..(r + 1) * vs * vs * 3].fill(x);
            o.direction[r] = x;
            o.reward[r] = r as f32 + 0.5;
            o.flags[r] = x;
            o.end[r] = x % 7;
            o.leader.vx[r] = -(x as i16);
            o.leader.vy[r] = 2 * x as i16;
            o.leader.heading[r] = x + 1;
            o.leader.age[r] = 7 * x as u16;
            o.plan[r * h..(r + 1) * h].fill(x + 2);
            o.leader_image[r * vs * vs * 3..(r + 1) * vs * vs * 3].fill(x + 3);
            o.leader_pose[r * 3..(r + 1) * 3].copy_from_slice(&[r as i32, 2 * r as i32, 3]);
        }
        o
    }

    #[test]
    fn copy_row_moves_every_column() {
        let mut src = numbered(4, 3, 2);
        src.belief_dim = 2;
        src.belief = (0..8).map(|v| v as f32).collect();
        let mut dst = src.zeroed_like(4);
        for r in 0..4 {
            dst.copy_row(3 - r, &src, r);
        }
        let back = dst.gather(&[3, 2, 1, 0]);
        assert_eq!(back, src);
        assert_eq!(src.view().to_owned(), src);
        let mut via_view = src.zeroed_like(4);
        via_view.copy_rows_from(0, &src.view(), 0, 4);
        assert_eq!(via_view, src);
        assert_eq!(src.concat(&src).gather(&[5]), src.gather(&[1]));
    }

    #[test]
    fn tuples_take_reward_and_termination_from_the_arrival() {
        let mut o = numbered(3, 3, 2);
        o.flags[2] = flags::TERMINATED;
        o.end[1] = End::MaxSteps.code(); // the time limit bootstraps
        o.end[2] = End::Lost.code(); // a task-rule ending does not, though the env calls it truncated
        let mut t = Tuples::zeroed(2, 3, 2);
        t.set_run(0, &o, 0, &[3]);
        t.set_run(1, &o, 1, &[1]);
        assert_eq!(t.reward, vec![1.5, 2.5]);
        assert_eq!(t.terminated, vec![false, true]);
        assert_eq!(t.s.gather(&[1]), o.gather(&[1]));
        assert_eq!(t.next.gather(&[1]), o.gather(&[2]));
        assert_eq!(t.gather(&[1, 0]).action, vec![1, 3]);
        let mut run = Tuples::zeroed(3, 3, 2);
        run.set_run(1, &o, 0, &[3, 1]);
        assert_eq!(run.gather(&[1, 2]), t);
        // the same tuples as pairs of rows of the record itself
        let pairs = Pairs { s: vec![0, 1], next: vec![1, 2], action: vec![3, 1] };
        assert_eq!(pairs.gather(&o), t);
    }

    #[test]
    fn episode_ids_keep_the_stream_above_the_number() {
        assert_eq!(episode_id(0, 5), 5);
        assert_eq!(episode_id(3, 1) >> EPISODE_BITS, 3);
        assert_eq!(Observations::object_ids(&[4, 1, 0, 2, 5, 1]).collect::<Vec<_>>(), vec![4, 2]);
    }

    #[test]
    fn end_codes_names_and_terminality_are_one_table() {
        for (code, e) in End::ALL.into_iter().enumerate() {
            assert_eq!(e.code() as usize, code);
            assert_eq!(End::from_code(code as u8), Some(e));
            assert_eq!(e.name().parse::<End>(), Ok(e));
            assert_eq!(code.to_string().parse::<End>(), Ok(e), "older files wrote the code");
            assert_eq!(e.to_string(), e.name());
        }
        assert_eq!(End::from_code(7), None);
        assert!("7".parse::<End>().is_err() && "escort".parse::<End>().is_err());
        let terminal: Vec<End> = End::ALL.into_iter().filter(|e| e.is_terminal()).collect();
        assert_eq!(
            terminal,
            [End::Escorted, End::Lost, End::Unescorted, End::FollowerGoal, End::FollowerLava]
        );
        assert_eq!(End::ENDINGS.to_vec(), End::ALL[1..].to_vec());
    }
}
