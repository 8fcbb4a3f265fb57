//! The exact ceiling of a task (SPEC §2, amended 2026-12-19): what an omniscient follower can
//! achieve, by exhaustive search over the joint state, beside scripted followers with less
//! information about the leader: (a) its true pose, (b) what the follower observes, (c) nothing,
//! and (d) the memoryless reactive follower, on its current view only (SPEC §7, amended
//! 2026-12-22). None of them has the leader's belief; [`Summary::best_without_belief`] names the
//! strongest, which the headroom is measured over.
//!
//! The search steps the task itself ([`PersonFollowing::step`] from [`PersonFollowing::set_joint`]
//! in dynamics-only mode), so it cannot drift from the rules; what it must get right is the state
//! key, [`JointState`]: follower pose, leader pose, wait counter, lost counter, unseen-on-goal
//! counter and step. The tests check it against random episodes (every reward, ending and next
//! state). The leader is deterministic, so an action sequence fixes the episode and the search
//! over the follower's four actions per state is the whole game tree:
//! * [`escortable`]: whether some action sequence escorts the leader (a reachability search,
//!   depth-first with a visited set; the step is left out of the key when no episode of this
//!   start can reach `max_steps`, which the leader's progress bounds);
//! * [`best`]: the best undiscounted return and whether escorting is possible, by memoised
//!   recursion over the full key (the step included: the follower's own goal reward and the
//!   `max_steps` cut depend on it, and it makes the state graph acyclic).

use obs::End;

use foldhash::{HashMap, HashMapExt, HashSet, HashSetExt};

use super::batch::BatchEnv;
use super::config::PersonFollowingConfig;
use super::person_following::{
    JointState, PersonFollowing, TaskError, scripted_blind, scripted_follower, scripted_reactive,
    scripted_true_pose,
};
use super::plan::{FORWARD, LEFT, RIGHT, STAY};
use super::split::Split;
use super::v3::{scripted_belief, scripted_belief_pose, scripted_front_pose, scripted_memoryless};

/// The columns of `gridworld ceiling --csv`, one row per episode: its index, key and start
/// distance, then escort (0/1) and return of the omniscient follower and of the scripted ones.
/// New columns go at the end: readers that index by position keep working. The reactive
/// follower's come first, then task v3's (DECISIONS 119): the memoryless, front-of-the-true-pose
/// and belief-told followers, and whether the leader's belief is false at the start.
pub const CSV_HEADER: [&str; 22] = [
    "episode",
    "key",
    "d0",
    "omniscient_escort",
    "omniscient_return",
    "true_pose_escort",
    "true_pose_return",
    "observed_escort",
    "observed_return",
    "blind_escort",
    "blind_return",
    "reactive_escort",
    "reactive_return",
    "memoryless_escort",
    "memoryless_return",
    "front_pose_escort",
    "front_pose_return",
    "belief_escort",
    "belief_return",
    "belief_pose_escort",
    "belief_pose_return",
    "false_belief_at_start",
];

/// The follower's actions in the order the searches try them.
const ACTIONS: [u8; 4] = [FORWARD, LEFT, RIGHT, STAY];

/// Whether the step count can matter from this start: the leader moves at least once every
/// `max_waits + 1` steps while not at the goal (each move lowers its distance by one), and once
/// there an episode ends within `lost_limit` steps unless `end_unseen_at_goal` is off.
fn step_matters(env: &PersonFollowing) -> bool {
    let c = env.config();
    if c.leader_searches {
        // A searching leader's way to the goal is longer than its plan from here: keep the step.
        return true;
    }
    let to_goal = env.leader_to_goal() as u64;
    !c.end_unseen_at_goal
        || (c.max_waits as u64 + 1) * to_goal + c.lost_limit as u64 + 1 >= c.max_steps as u64
}

/// Whether some follower can escort the leader from `env`'s current state. Leaves `env` in an
/// arbitrary state of the same episode (restore it with [`PersonFollowing::set_joint`]).
pub fn escortable(env: &mut PersonFollowing) -> bool {
    let keep_step = step_matters(env);
    let was = env.dynamics_only();
    env.set_dynamics_only(true);
    let mut seen = HashSet::new();
    let start = env.joint();
    let found = reach(env, start, keep_step, &mut seen);
    env.set_dynamics_only(was);
    found
}

fn reach(env: &mut PersonFollowing, s: JointState, keep_step: bool, seen: &mut HashSet<JointState>) -> bool {
    let key = if keep_step { s } else { JointState { step: 0, ..s } };
    if !seen.insert(key) {
        return false;
    }
    for a in ACTIONS {
        env.set_joint(s);
        let end = env.step(a).expect("valid action").end;
        if end == End::Escorted {
            return true;
        }
        if end == End::Running && reach(env, env.joint(), keep_step, seen) {
            return true;
        }
    }
    false
}

/// What the omniscient follower can achieve from a state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Best {
    /// The best undiscounted return from here to the episode's end.
    pub ret: f64,
    /// Whether some action sequence escorts the leader.
    pub escort: bool,
    /// States the search visited.
    pub states: usize,
}

/// The best return and escort possibility from `env`'s current state (see the module docs).
/// Leaves `env` in an arbitrary state of the same episode.
pub fn best(env: &mut PersonFollowing) -> Best {
    let was = env.dynamics_only();
    env.set_dynamics_only(true);
    let mut memo = HashMap::new();
    let start = env.joint();
    let (ret, escort) = value(env, start, &mut memo);
    env.set_dynamics_only(was);
    Best { ret, escort, states: memo.len() }
}

fn value(
    env: &mut PersonFollowing,
    s: JointState,
    memo: &mut HashMap<JointState, (f64, bool)>,
) -> (f64, bool) {
    if let Some(&v) = memo.get(&s) {
        return v;
    }
    let mut out = (f64::NEG_INFINITY, false);
    for a in ACTIONS {
        env.set_joint(s);
        let step = env.step(a).expect("valid action");
        let (v, e) = if step.end == End::Running {
            let (v, e) = value(env, env.joint(), memo);
            (step.reward + v, e)
        } else {
            (step.reward, step.end == End::Escorted)
        };
        out = (out.0.max(v), out.1 || e);
    }
    memo.insert(s, out);
    out
}

/// One scripted follower's episode from a start: whether it escorted and its return.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    pub escorted: bool,
    pub ret: f64,
    /// The follower's decisions, and those taken while the leader's belief was false (v3).
    pub steps: u32,
    pub false_belief_steps: u32,
}

/// Plays `follower` on a copy of `env` (at an episode's start) to the episode's end.
pub fn play(env: &PersonFollowing, follower: fn(&mut PersonFollowing) -> u8) -> Outcome {
    let mut e = env.clone();
    let (mut steps, mut false_belief_steps) = (0, 0);
    loop {
        steps += 1;
        false_belief_steps += u32::from(e.leader_belief_false());
        let a = follower(&mut e);
        let step = e.step(a).expect("scripted actions are valid");
        if step.end != End::Running {
            let escorted = step.end == End::Escorted;
            return Outcome { escorted, ret: e.episode_return(), steps, false_belief_steps };
        }
    }
}

/// The ceiling of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeCeiling {
    /// The episode's key ([`super::split::episode_key`]).
    pub key: u64,
    /// The leader's plan distance from the follower at the start.
    pub d0: u16,
    pub omniscient: Best,
    /// (a) the scripted follower told the leader's true pose every step.
    pub true_pose: Outcome,
    /// (b) the scripted follower on what it observes (the last-seen pose carried by odometry).
    pub observed: Outcome,
    /// (c) the scripted follower that knows nothing of the leader (its own view only).
    pub blind: Outcome,
    /// (d) the memoryless reactive follower (its current view and the leader when in it).
    pub reactive: Outcome,
    /// v3's followers ([`super::v3`]): its current view only; in front of the true pose; told
    /// the leader's belief with the observed pose; told the belief and the true pose.
    pub memoryless: Outcome,
    pub front_pose: Outcome,
    pub belief: Outcome,
    pub belief_pose: Outcome,
    /// Whether the leader's belief is false at the start (v3: the goal is not where it first
    /// looks for it).
    pub false_belief_at_start: bool,
}

/// The ceiling of the episode `env` is at the start of.
pub fn episode(env: &PersonFollowing) -> EpisodeCeiling {
    let mut e = env.clone();
    EpisodeCeiling {
        key: env.episode_key(),
        d0: env.last_step().distance,
        omniscient: best(&mut e),
        true_pose: play(env, scripted_true_pose),
        observed: play(env, scripted_follower),
        blind: play(env, scripted_blind),
        reactive: play(env, scripted_reactive),
        memoryless: play(env, scripted_memoryless),
        front_pose: play(env, scripted_front_pose),
        belief: play(env, scripted_belief),
        belief_pose: play(env, scripted_belief_pose),
        false_belief_at_start: env.leader_belief_false(),
    }
}

/// A task's ceiling over its evaluation episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct Ceiling {
    pub episodes: Vec<EpisodeCeiling>,
    /// Draws the evaluation streams threw away as unwinnable, over all they judged (v2; 0 for v1).
    pub rejection_rate: f64,
}

/// The evaluation episodes of a task: the first episode of each of `n` evaluation streams
/// ([`Split::Eval`]) of `seed`, exactly what the learner's greedy evaluation plays.
pub fn evaluation_episodes(
    cfg: PersonFollowingConfig,
    n: usize,
    seed: u64,
) -> Result<Vec<PersonFollowing>, TaskError> {
    first_episodes(cfg, n, seed, Split::Eval)
}

/// The first episode of each of `n` streams of `split` of `seed`.
pub fn first_episodes(
    cfg: PersonFollowingConfig,
    n: usize,
    seed: u64,
    split: Split,
) -> Result<Vec<PersonFollowing>, TaskError> {
    Ok(BatchEnv::with_split(cfg, n, seed, split)?.into_envs())
}

/// The ceiling of the first episodes of `n` streams of `split` of `seed` (with [`Split::Eval`]
/// and the evaluation seed: the [`evaluation_episodes`]), searched on `threads` threads.
pub fn ceiling(
    cfg: PersonFollowingConfig,
    n: usize,
    seed: u64,
    split: Split,
    threads: usize,
) -> Result<Ceiling, TaskError> {
    let envs = first_episodes(cfg, n, seed, split)?;
    let threads = threads.clamp(1, n.max(1));
    let chunk = n.div_ceil(threads).max(1);
    let episodes: Vec<EpisodeCeiling> = std::thread::scope(|scope| {
        let handles: Vec<_> = envs
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(episode).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("a ceiling thread panicked")).collect()
    });
    let (mut judged, mut unwinnable) = (0u64, 0u64);
    for e in &envs {
        let r = e.redraws();
        judged += r.accepted + r.unwinnable;
        unwinnable += r.unwinnable;
    }
    let rejection_rate = if judged == 0 { 0.0 } else { unwinnable as f64 / judged as f64 };
    Ok(Ceiling { episodes, rejection_rate })
}

/// Rates and means of a ceiling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub episodes: usize,
    pub omniscient_escort: f64,
    pub omniscient_return: f64,
    pub true_pose_escort: f64,
    pub true_pose_return: f64,
    pub observed_escort: f64,
    pub observed_return: f64,
    pub blind_escort: f64,
    pub blind_return: f64,
    pub reactive_escort: f64,
    pub reactive_return: f64,
    pub memoryless_escort: f64,
    pub memoryless_return: f64,
    pub front_pose_escort: f64,
    pub front_pose_return: f64,
    pub belief_escort: f64,
    pub belief_return: f64,
    pub belief_pose_escort: f64,
    pub belief_pose_return: f64,
}

/// One follower's episodes split by whether the leader's belief was ever false (v3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FalseBeliefSplit {
    /// Share of the follower's decisions taken while the leader's belief was false.
    pub share: f64,
    /// Episodes with such a moment, and the escort rate on them.
    pub with: usize,
    pub with_escort: f64,
    /// Episodes without one, and the escort rate on them.
    pub without: usize,
    pub without_escort: f64,
}

impl Ceiling {
    /// Escort rates (fractions) and mean returns.
    pub fn summary(&self) -> Summary {
        let n = self.episodes.len().max(1) as f64;
        let rate =
            |f: &dyn Fn(&EpisodeCeiling) -> bool| self.episodes.iter().filter(|e| f(e)).count() as f64 / n;
        let mean = |f: &dyn Fn(&EpisodeCeiling) -> f64| self.episodes.iter().map(f).sum::<f64>() / n;
        Summary {
            episodes: self.episodes.len(),
            omniscient_escort: rate(&|e| e.omniscient.escort),
            omniscient_return: mean(&|e| e.omniscient.ret),
            true_pose_escort: rate(&|e| e.true_pose.escorted),
            true_pose_return: mean(&|e| e.true_pose.ret),
            observed_escort: rate(&|e| e.observed.escorted),
            observed_return: mean(&|e| e.observed.ret),
            blind_escort: rate(&|e| e.blind.escorted),
            blind_return: mean(&|e| e.blind.ret),
            reactive_escort: rate(&|e| e.reactive.escorted),
            reactive_return: mean(&|e| e.reactive.ret),
            memoryless_escort: rate(&|e| e.memoryless.escorted),
            memoryless_return: mean(&|e| e.memoryless.ret),
            front_pose_escort: rate(&|e| e.front_pose.escorted),
            front_pose_return: mean(&|e| e.front_pose.ret),
            belief_escort: rate(&|e| e.belief.escorted),
            belief_return: mean(&|e| e.belief.ret),
            belief_pose_escort: rate(&|e| e.belief_pose.escorted),
            belief_pose_return: mean(&|e| e.belief_pose.ret),
        }
    }

    /// The follower `pick` chooses, split by whether the leader's belief was ever false.
    pub fn false_belief_split(&self, pick: fn(&EpisodeCeiling) -> Outcome) -> FalseBeliefSplit {
        let outcomes: Vec<Outcome> = self.episodes.iter().map(pick).collect();
        let steps: u64 = outcomes.iter().map(|o| o.steps as u64).sum();
        let false_steps: u64 = outcomes.iter().map(|o| o.false_belief_steps as u64).sum();
        let part = |with: bool| {
            let v: Vec<&Outcome> = outcomes.iter().filter(|o| (o.false_belief_steps > 0) == with).collect();
            let escorted = v.iter().filter(|o| o.escorted).count();
            (v.len(), if v.is_empty() { 0.0 } else { escorted as f64 / v.len() as f64 })
        };
        let ((with, with_escort), (without, without_escort)) = (part(true), part(false));
        FalseBeliefSplit {
            share: if steps == 0 { 0.0 } else { false_steps as f64 / steps as f64 },
            with,
            with_escort,
            without,
            without_escort,
        }
    }
}

/// The followers that have no access to the leader's belief and are told something of the
/// leader: (a) true pose, (b) observed, (d) reactive. (c) knows nothing of the leader and never
/// beats (b); the omniscient follower is the ceiling itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WithoutBelief {
    TruePose,
    Observed,
    Reactive,
}

impl WithoutBelief {
    /// In the order of the table; the first of equals wins.
    pub const ALL: [WithoutBelief; 3] =
        [WithoutBelief::TruePose, WithoutBelief::Observed, WithoutBelief::Reactive];

    /// Its row's label in `gridworld ceiling`'s table.
    pub fn label(self) -> &'static str {
        match self {
            WithoutBelief::TruePose => "(a) scripted, leader's true pose",
            WithoutBelief::Observed => "(b) scripted, what it observes",
            WithoutBelief::Reactive => "(d) scripted, reactive (memoryless)",
        }
    }

    /// Its JSON key (`gridworld ceiling --json`).
    pub fn key(self) -> &'static str {
        match self {
            WithoutBelief::TruePose => "scripted_true_pose",
            WithoutBelief::Observed => "scripted_observed",
            WithoutBelief::Reactive => "scripted_reactive",
        }
    }

    /// Its escort rate in a summary.
    pub fn escort(self, s: &Summary) -> f64 {
        match self {
            WithoutBelief::TruePose => s.true_pose_escort,
            WithoutBelief::Observed => s.observed_escort,
            WithoutBelief::Reactive => s.reactive_escort,
        }
    }
}

impl Summary {
    /// The follower without the leader's belief with the highest escort rate, and that rate.
    pub fn best_without_belief(&self) -> (WithoutBelief, f64) {
        let mut best = (WithoutBelief::TruePose, self.true_pose_escort);
        for f in WithoutBelief::ALL {
            if f.escort(self) > best.1 {
                best = (f, f.escort(self));
            }
        }
        best
    }

    /// The headroom (SPEC §7, amended 2026-12-22): the omniscient escort rate minus the best
    /// follower's without the leader's belief.
    pub fn headroom(&self) -> f64 {
        self.omniscient_escort - self.best_without_belief().1
    }
}
