//! Task v3 (DECISIONS 119): the searching leader acts on what it sees, its belief and the
//! false-belief flag, the leader as the witness, and the exact search's key with the leader's
//! belief in it.

use std::collections::HashSet;

use obs::End;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::plan::{FORWARD, LEFT, RIGHT, STAY};
use super::v3::{scripted_belief, scripted_front_pose};
use super::{BELIEF_GOAL, PersonFollowing, PersonFollowingConfig, Split, Witness, ceiling};
use crate::grid::{Grid, Pose};

fn preset(name: &str) -> PersonFollowingConfig {
    PersonFollowingConfig::preset(name).unwrap()
}

fn open_room() -> Grid {
    let mut g = Grid::new(9, 9);
    g.wall_border();
    g
}

#[test]
fn v3_presets_are_v2_with_the_v3_rules() {
    for (name, v2) in [("pf9-v3", "pf9-v2"), ("pf11-v3", "pf11-v2"), ("pf13-v3", "pf13-v2")] {
        let c = preset(name);
        let expected = PersonFollowingConfig {
            see_through: false,
            leader_searches: true,
            witness: Witness::Leader,
            leader_sees_own_cell: true,
            ..preset(v2)
        };
        assert_eq!(c, expected, "{name}");
    }
    // The new fields default to v1/v2 behaviour, and old task files without them still load.
    let d = PersonFollowingConfig::default();
    assert!(!d.leader_searches && d.witness == Witness::Follower && !d.leader_sees_own_cell);
    let old: PersonFollowingConfig = serde_json::from_str(r#"{"generator": "v2", "size": 11}"#).unwrap();
    assert_eq!((old.leader_searches, old.witness), (false, Witness::Follower));
    let b = PersonFollowingConfig::resolve("pf9-v3", &["leader_sees_own_cell=false".into()]).unwrap();
    assert!(!b.leader_sees_own_cell);
}

/// Two episodes on an open 9×9 room that differ only in what the leader sees: the leader at
/// (4,4) facing up, the follower behind it at (4,6) facing down; the goal at (3,2), in the
/// leader's view, or at (1,7), in nobody's view. The follower's view is the same in both.
fn twins() -> (PersonFollowing, PersonFollowing) {
    let cfg =
        PersonFollowingConfig { max_waits: 0, lost_limit: 10_000, max_steps: 1_000, ..preset("pf9-v3") };
    let make = |goal: (i32, i32)| {
        let mut g = open_room();
        g.set(goal.0, goal.1, Some(crate::object::Object::of(crate::object::Kind::Goal)));
        let mut env = PersonFollowing::with_split(cfg, 0, 0, Split::Any).unwrap();
        env.reset_custom(&g, Pose::new(4, 6, 1), Pose::new(4, 4, 3), goal).unwrap();
        env
    };
    (make((3, 2)), make((1, 7)))
}

#[test]
fn the_v3_leader_acts_on_what_it_sees() {
    let (mut sees, mut blind) = twins();
    assert_eq!(sees.ego_image(), blind.ego_image(), "the follower's view is the same");
    assert_eq!(sees.leader_estimate(), blind.leader_estimate());
    assert_ne!(sees.leader_image(), blind.leader_image(), "the leader's view differs");
    // Seeing the goal, it believes the goal is there; not seeing it, it believes v1's goal cell.
    assert_eq!(sees.joint().belief, BELIEF_GOAL);
    assert_eq!(sees.leader_belief(), (3, 2));
    assert_eq!(blind.leader_belief(), (7, 7));
    sees.step(STAY).unwrap();
    blind.step(STAY).unwrap();
    assert_eq!(sees.leader(), Pose::new(4, 3, 3), "towards the goal it sees: forward");
    assert_eq!(blind.leader(), Pose::new(4, 4, 0), "towards (7,7): it turns right");
    // A v2 leader (it knows the goal) does not care what it sees: both go the same way.
    let cfg = PersonFollowingConfig { leader_searches: false, ..*sees.config() };
    let mut a = PersonFollowing::with_split(cfg, 0, 0, Split::Any).unwrap();
    a.reset_custom(blind.grid(), Pose::new(4, 6, 1), Pose::new(4, 4, 3), (1, 7)).unwrap();
    assert_eq!(a.leader_belief(), (1, 7));
}

#[test]
fn the_false_belief_flag_follows_the_leaders_belief() {
    let (sees, mut blind) = twins();
    assert!(!sees.leader_belief_false());
    assert!(blind.leader_belief_false(), "it believes the goal is on (7,7); it is on (1,7)");
    // Walking its plan it reaches (7,7), finds no goal and believes the next corner, (1,7):
    // the goal, which it then sees. The flag stays on until then and goes off for good.
    let mut flags = Vec::new();
    for _ in 0..40 {
        flags.push(blind.leader_belief_false());
        let s = blind.step(STAY).unwrap();
        if s.end != End::Running {
            break;
        }
    }
    let off = flags.iter().position(|f| !f).expect("the leader found the goal");
    assert!(off > 5 && flags[..off].iter().all(|&f| f) && flags[off..].iter().all(|&f| !f), "{flags:?}");
    // v2 leaders know the goal: their belief is never false.
    let mut env = PersonFollowing::new(preset("pf9-v2"), 3, 0).unwrap();
    for _ in 0..50 {
        env.reset();
        assert!(!env.leader_belief_false());
    }
}

#[test]
fn the_v3_leader_waits_for_the_follower_it_does_not_see_and_must_see_its_escort() {
    // The follower behind the leader (unseen): the leader waits max_waits steps, then moves.
    let cfg = preset("pf9-v3");
    let mut env = PersonFollowing::with_split(cfg, 0, 0, Split::Any).unwrap();
    let mut g = open_room();
    g.set(4, 1, Some(crate::object::Object::of(crate::object::Kind::Goal)));
    env.reset_custom(&g, Pose::new(4, 6, 3), Pose::new(4, 5, 3), (4, 1)).unwrap();
    assert!(!env.leader_sees_follower());
    for _ in 0..cfg.max_waits {
        env.step(STAY).unwrap();
        assert_eq!(env.leader(), Pose::new(4, 5, 3), "waits while it does not see the follower");
    }
    env.step(STAY).unwrap();
    assert_eq!(env.leader(), Pose::new(4, 4, 3), "moves on the next step");
    // In front of it (seen), it moves every step.
    env.reset_custom(&g, Pose::new(3, 3, 3), Pose::new(4, 5, 3), (4, 1)).unwrap();
    assert!(env.leader_sees_follower());
    env.step(STAY).unwrap();
    assert_eq!(env.leader(), Pose::new(4, 4, 3));
    // On the goal with the follower behind it, seen by the follower but not by the leader: no
    // escort, and after lost_limit such steps the episode ends unescorted.
    let mut env =
        PersonFollowing::with_split(PersonFollowingConfig { max_waits: 0, ..cfg }, 0, 0, Split::Any).unwrap();
    env.reset_custom(&g, Pose::new(4, 3, 3), Pose::new(4, 2, 3), (4, 1)).unwrap();
    let s = env.step(STAY).unwrap();
    assert_eq!(env.leader(), Pose::new(4, 1, 3));
    assert_eq!(s.end, End::Running, "the follower sees the leader on the goal; the leader does not see it");
    let mut end = End::Running;
    for _ in 0..cfg.lost_limit {
        end = env.step(STAY).unwrap().end;
    }
    assert_eq!(end, End::Unescorted);
    // Beside the leader on the goal (in its view): escorted.
    env.reset_custom(&g, Pose::new(3, 1, 3), Pose::new(4, 2, 3), (4, 1)).unwrap();
    assert_eq!(env.step(STAY).unwrap().end, End::Escorted);
    // Sharing the leader's cell counts as seen only with leader_sees_own_cell.
    for own in [true, false] {
        let c = PersonFollowingConfig { leader_sees_own_cell: own, ..cfg };
        let mut e = PersonFollowing::with_split(c, 0, 0, Split::Any).unwrap();
        e.reset_custom(&g, Pose::new(4, 5, 3), Pose::new(4, 5, 3), (4, 1)).unwrap();
        assert_eq!(e.leader_sees_follower(), own);
    }
}

#[test]
fn the_search_key_with_the_leaders_belief_determines_every_step_of_v3() {
    // As v2_tests' key test, on both v3 designs, driven by the v3 followers (long episodes in
    // which the leader's belief changes) and random actions.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let actions = [LEFT, RIGHT, FORWARD, STAY];
    for own in [true, false] {
        let mut cfg = PersonFollowingConfig { leader_sees_own_cell: own, ..preset("pf9-v3") };
        cfg.max_steps = 80;
        let mut env = PersonFollowing::with_split(cfg, 5, 1, Split::Any).unwrap();
        let (mut steps, mut beliefs, mut ends) = (0, HashSet::new(), HashSet::new());
        for _ in 0..60 {
            let mut probe = env.clone();
            probe.set_dynamics_only(true);
            loop {
                let before = env.joint();
                beliefs.insert(before.belief);
                let a = match rng.random_range(0..10) {
                    0..3 => actions[rng.random_range(0..4)],
                    3..6 => scripted_front_pose(&mut env),
                    _ => scripted_belief(&mut env),
                };
                let s = env.step(a).unwrap();
                probe.set_joint(before);
                let p = probe.step(a).unwrap();
                assert_eq!(p, s, "own cell {own}: step from {before:?} with action {a}");
                assert_eq!(probe.joint(), env.joint(), "own cell {own}: next state");
                assert_eq!(probe.leader_belief_false(), env.leader_belief_false());
                steps += 1;
                if s.end != End::Running {
                    ends.insert(s.end);
                    break;
                }
            }
            env.reset();
        }
        assert!(steps > 600, "{steps} steps checked");
        assert!(beliefs.len() >= 3 && beliefs.contains(&BELIEF_GOAL), "beliefs seen {beliefs:?}");
        assert!(ends.len() >= 2, "endings seen {ends:?}");
    }
}

#[test]
fn every_v3_episode_is_winnable_and_the_ceiling_bounds_the_scripted_followers() {
    let c = ceiling::ceiling(preset("pf9-v3"), 12, super::split::EVAL_SEED, Split::Eval, 2).unwrap();
    for e in &c.episodes {
        assert!(e.omniscient.escort, "an accepted v3 episode that no follower can escort");
        for o in [e.true_pose, e.observed, e.blind, e.memoryless, e.front_pose, e.belief, e.belief_pose] {
            assert!(o.ret <= e.omniscient.ret + 1e-9, "a scripted follower beat the exhaustive search");
            assert!(o.false_belief_steps <= o.steps);
        }
    }
}

#[test]
fn no_v3_evaluation_episode_can_occur_in_training() {
    let cfg = preset("pf9-v3");
    let eval: HashSet<u64> = ceiling::evaluation_episodes(cfg, 20, super::split::EVAL_SEED)
        .unwrap()
        .iter()
        .map(|e| e.episode_key())
        .collect();
    let mut env = PersonFollowing::new(cfg, super::split::EVAL_SEED, 0).unwrap();
    for _ in 0..60 {
        let k = env.episode_key();
        assert!(!Split::Eval.admits(k) && !eval.contains(&k), "an evaluation episode in training");
        env.reset();
    }
}
