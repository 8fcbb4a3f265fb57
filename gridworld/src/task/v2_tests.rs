//! Task v2 (SPEC §2, amended 2026-12-19), the held-out split (SPEC §7) and the ceiling search:
//! the generator's start and goal rules, that every v2 episode is winnable, the unseen-on-goal
//! ending, that no evaluation episode can occur in training, and that the search's state key
//! captures everything the dynamics depend on.

use std::collections::HashSet;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ceiling::{self, evaluation_episodes};
use super::plan::{FORWARD, LEFT, RIGHT, STAY};
use obs::End;

use super::{
    Generator, PRESETS, PersonFollowing, PersonFollowingConfig, Split, scripted_follower, scripted_reactive,
};
use crate::grid::{Grid, Pose};
use crate::layout::Layout;
use crate::view::world_to_view;

fn preset(name: &str) -> PersonFollowingConfig {
    PersonFollowingConfig::preset(name).unwrap()
}

/// The v1 and v2 presets (task v3's have their own tests in `v3_tests`: their resets run the
/// exact search far more often, too slow for these draws).
fn v1_v2_presets() -> impl Iterator<Item = &'static str> {
    PRESETS.into_iter().filter(|name| !name.ends_with("-v3"))
}

/// Cell-level breadth-first distance with turns, written independently of `plan.rs`: the least
/// number of left/right/forward actions from `from` to any pose on `cell`.
fn plan_distance(g: &Grid, from: Pose, cell: (i32, i32)) -> Option<u16> {
    let free = |x: i32, y: i32| g.get(x, y).is_none_or(|o| o.can_overlap());
    let mut seen = HashSet::new();
    let mut frontier = vec![from];
    seen.insert(from);
    for d in 0..=u16::MAX {
        if frontier.iter().any(|p| (p.x, p.y) == cell) {
            return Some(d);
        }
        let mut next = Vec::new();
        for p in frontier {
            let (fx, fy) = p.front();
            let mut succ = vec![p.left(), p.right()];
            if free(fx, fy) {
                succ.push(Pose::new(fx, fy, p.dir));
            }
            for q in succ {
                if seen.insert(q) {
                    next.push(q);
                }
            }
        }
        if next.is_empty() {
            return None;
        }
        frontier = next;
    }
    None
}

#[test]
fn presets_resolve_with_overrides_and_name_their_errors() {
    for name in PRESETS {
        preset(name).validate().unwrap();
    }
    assert_eq!(preset("pf9-v1"), PersonFollowingConfig::default());
    let c = preset("pf11-v2");
    assert_eq!(
        (c.generator, c.size, c.rivers, c.min_goal_distance, c.end_unseen_at_goal),
        (Generator::V2, 11, 2, 8, true)
    );
    let o =
        PersonFollowingConfig::resolve("pf13-v2", &["lost_limit=8".into(), "rewards.escort_bonus=50".into()])
            .unwrap();
    assert_eq!((o.size, o.lost_limit, o.rewards.escort_bonus), (13, 8, 50.0));
    assert!(PersonFollowingConfig::resolve("pf10-v2", &[]).unwrap_err().contains("no task preset"));
    assert!(
        PersonFollowingConfig::resolve("pf9-v2", &["lost_limt=8".into()]).unwrap_err().contains("lost_limt")
    );
    assert!(PersonFollowingConfig::resolve("pf9-v2", &["size=10".into()]).unwrap_err().contains("odd"));
}

#[test]
fn v2_starts_and_goals_follow_the_rules() {
    for name in ["pf9-v2", "pf11-v2", "pf13-v2"] {
        let cfg = preset(name);
        let mut env = PersonFollowing::new(cfg, 7, 0).unwrap();
        let mut follower_poses = HashSet::new();
        let mut goals = HashSet::new();
        let mut headings = HashSet::new();
        for _ in 0..300 {
            env.reset();
            let (g, f, l, goal) = (env.grid().clone(), env.follower(), env.leader(), env.goal());
            follower_poses.insert(f);
            goals.insert(goal);
            headings.insert(l.dir);
            // The leader in view, visible, within `near` (and not on the follower's cell).
            let (vx, vy) = world_to_view(f, cfg.view_size, l.x, l.y);
            let vs = cfg.view_size as i32;
            assert!((0..vs).contains(&vx) && (0..vs).contains(&vy), "{name}: leader out of view");
            assert!(env.ego_scratch().visible(vx as usize, vy as usize));
            let d0 = plan_distance(&g, f, (l.x, l.y)).unwrap();
            assert!((1..=cfg.near).contains(&d0), "{name}: d0 = {d0}");
            assert_eq!(env.last_step().distance, d0);
            // The goal far enough from the leader, and reachable: every start search respects walls.
            let dg = plan_distance(&g, l, goal).expect("the goal is reachable from the leader's start");
            assert!(dg >= cfg.min_goal_distance, "{name}: goal {dg} plan steps from the leader");
            assert_eq!(env.leader_to_goal(), dg);
            assert!(env.leader_estimate().visible);
        }
        assert!(follower_poses.len() > 100, "{name}: random follower starts ({})", follower_poses.len());
        assert!(goals.len() > 20, "{name}: random goals ({})", goals.len());
        assert_eq!(headings.len(), 4, "{name}: random leader headings");
    }
}

#[test]
fn every_v2_episode_is_winnable_and_the_rejected_ones_are_counted() {
    for name in ["pf9-v2", "pf11-v2"] {
        let mut env = PersonFollowing::new(preset(name), 11, 2).unwrap();
        for _ in 0..60 {
            env.reset();
            let mut probe = env.clone();
            let b = ceiling::best(&mut probe);
            assert!(b.escort, "{name}: an accepted episode that no follower can escort");
            assert!(b.ret > 100.0);
        }
        let r = env.redraws();
        assert_eq!(r.accepted, 61);
        assert!(r.other_split > 0, "{name}: training streams skip evaluation episodes");
    }
    // Over many draws some are unwinnable (the generator's rejection is real).
    let mut env = PersonFollowing::new(preset("pf13-v2"), 3, 0).unwrap();
    for _ in 0..400 {
        env.reset();
    }
    assert!(env.redraws().unwinnable > 0, "{:?}", env.redraws());
}

#[test]
fn v1_leaders_start_where_the_goal_can_be_reached() {
    // Two-river 13×13 maps can seal a room; the published start search ignored walls.
    let cfg = PersonFollowingConfig { size: 13, rivers: 2, ..PersonFollowingConfig::default() };
    let mut env = PersonFollowing::with_split(cfg, 5, 0, Split::Any).unwrap();
    for _ in 0..500 {
        env.reset();
        let (g, l) = (env.grid().clone(), env.leader());
        assert!(plan_distance(&g, l, env.goal()).is_some(), "leader sealed in at {l:?}");
    }
}

#[test]
fn a_leader_on_the_goal_unseen_for_lost_limit_steps_ends_the_episode() {
    let layout = Layout::parse(
        "#########\n#.......#\n#.......#\n#.......#\n#.......#\n#.......#\n#.......#\n#......G#\n#########\n",
    )
    .unwrap();
    // The follower at (7,6) facing up; the leader on the goal (7,7) right behind it: d = 3
    // (turn, turn, forward), unseen.
    for (rule, ends) in [(true, true), (false, false)] {
        let cfg = PersonFollowingConfig { end_unseen_at_goal: rule, ..PersonFollowingConfig::default() };
        let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
        env.reset_custom(&layout.grid, Pose::new(7, 6, 3), Pose::new(7, 7, 0), (7, 7)).unwrap();
        for k in 1..=cfg.lost_limit + 2 {
            let s = env.step(STAY).unwrap();
            assert_eq!(s.distance, 3);
            assert!((s.reward - 1.5 / 4.0).abs() < 1e-12, "near bonus only");
            let over = ends && k >= cfg.lost_limit;
            assert_eq!(s.end, if over { End::Unescorted } else { End::Running }, "step {k}");
            assert_eq!(s.truncated, over);
            if over {
                break;
            }
        }
    }
}

#[test]
fn no_evaluation_episode_can_occur_in_training() {
    for name in v1_v2_presets() {
        let cfg = preset(name);
        let eval: Vec<u64> = evaluation_episodes(cfg, 50, super::split::EVAL_SEED)
            .unwrap()
            .iter()
            .map(|e| e.episode_key())
            .collect();
        assert!(eval.iter().all(|&k| Split::Eval.admits(k) && !Split::Train.admits(k)));
        let eval: HashSet<u64> = eval.into_iter().collect();
        // Training streams of several seeds, the evaluation seed among them.
        for seed in [1, 2, super::split::EVAL_SEED] {
            let mut env = PersonFollowing::new(cfg, seed, 0).unwrap();
            for _ in 0..300 {
                let k = env.episode_key();
                assert!(
                    !Split::Eval.admits(k) && !eval.contains(&k),
                    "{name}: an evaluation episode in training"
                );
                env.reset();
            }
        }
    }
    // The rule is a function of the episode alone: the same key for the same start, whatever
    // stream drew it, and the 200 evaluation episodes are the same every time (paired runs).
    let cfg = preset("pf9-v2");
    let a = evaluation_episodes(cfg, 200, 77).unwrap();
    let b = evaluation_episodes(cfg, 200, 77).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (x.episode_key(), x.follower(), x.leader(), x.goal()),
            (y.episode_key(), y.follower(), y.leader(), y.goal())
        );
        assert_eq!(x.grid(), y.grid());
    }
    let keys = |v: &[PersonFollowing]| v.iter().map(|e| e.episode_key()).collect::<HashSet<_>>();
    assert!(keys(&a).len() > 190, "v2 evaluation episodes are (almost all) distinct");
    // pf9-v1 has only 42 episodes (one per map): its evaluation set is the maps whose key the rule
    // admits, and training never sees them.
    let v1 = evaluation_episodes(preset("pf9-v1"), 200, 1).unwrap();
    let maps = keys(&v1);
    assert!((2..=12).contains(&maps.len()), "{} evaluation maps of 42", maps.len());
}

#[test]
fn the_search_state_key_determines_every_reward_ending_and_next_state() {
    // Random episodes, full observations; at every step an independent copy of the episode is put
    // into the recorded joint state and stepped with the same action, dynamics only: the reward,
    // the ending, the distance and the next joint state must match.
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let actions = [LEFT, RIGHT, FORWARD, STAY];
    for name in v1_v2_presets() {
        let mut cfg = preset(name);
        cfg.max_steps = 60; // so that the max_steps ending is exercised too
        let mut env = PersonFollowing::with_split(cfg, 9, 1, Split::Any).unwrap();
        let (mut steps, mut ends) = (0, HashSet::new());
        for _ in 0..150 {
            let mut probe = env.clone();
            probe.set_dynamics_only(true);
            loop {
                let before = env.joint();
                // Mostly follow the leader (long episodes), sometimes act at random.
                let a = if rng.random_bool(0.3) {
                    actions[rng.random_range(0..4)]
                } else {
                    super::scripted_follower(&mut env)
                };
                let s = env.step(a).unwrap();
                probe.set_joint(before);
                let p = probe.step(a).unwrap();
                assert_eq!(p, s, "{name}: step from {before:?} with action {a}");
                assert_eq!(probe.joint(), env.joint(), "{name}: next state");
                steps += 1;
                if s.end != End::Running {
                    ends.insert(s.end);
                    break;
                }
            }
            env.reset();
        }
        assert!(steps > 1000, "{name}: {steps} steps checked");
        assert!(ends.len() >= 2, "{name}: endings seen {ends:?}");
    }
}

#[test]
fn the_ceiling_bounds_every_scripted_follower_and_reproduces_the_v1_figure() {
    let cfg = preset("pf9-v2");
    let c = ceiling::ceiling(cfg, 30, super::split::EVAL_SEED, Split::Eval, 2).unwrap();
    for e in &c.episodes {
        assert!(e.omniscient.escort, "v2 episodes are winnable");
        for o in [e.true_pose, e.observed, e.blind, e.reactive] {
            assert!(o.ret <= e.omniscient.ret + 1e-9, "a scripted follower beat the exhaustive search");
            assert!(!o.escorted || e.omniscient.escort);
        }
    }
    let s = c.summary();
    assert_eq!(s.omniscient_escort, 1.0);
    assert!(s.true_pose_escort >= s.blind_escort && s.observed_escort > s.blind_escort);
    assert!(s.reactive_escort > s.blind_escort, "seeing the leader now beats never looking for it");
    // Issue 19's independent search on pf9-v1 (streams 0..199 of seed 1 000 000, every map):
    // an omniscient follower escorts exactly 64.0 %.
    let v1 = ceiling::ceiling(preset("pf9-v1"), 200, 1_000_000, Split::Any, 2).unwrap();
    assert_eq!(v1.summary().omniscient_escort, 0.64);
}

#[test]
fn the_reactive_follower_gets_the_same_action_from_the_same_view_whatever_came_before() {
    // At every step of played evaluation episodes, a fresh episode started at the same poses
    // (the same view, no history) gets the same action. The follower with memory does not.
    let (mut steps, mut memory_told) = (0, 0);
    for env in evaluation_episodes(preset("pf9-v2"), 20, super::split::EVAL_SEED).unwrap() {
        let mut env = env.clone();
        loop {
            let mut fresh = env.clone();
            let grid = env.grid().clone();
            fresh.reset_custom(&grid, env.follower(), env.leader(), env.goal()).unwrap();
            assert_eq!(fresh.ego_image(), env.ego_image());
            let a = scripted_reactive(&mut env);
            assert_eq!(
                scripted_reactive(&mut fresh),
                a,
                "step {} of {:016x}",
                env.step_count(),
                env.episode_key()
            );
            memory_told += usize::from(scripted_follower(&mut fresh) != scripted_follower(&mut env));
            steps += 1;
            if env.step(a).unwrap().end != End::Running {
                break;
            }
        }
    }
    assert!(steps > 100 && memory_told > 0, "{steps} steps, {memory_told} told apart by memory");
}

#[test]
fn the_best_follower_without_the_leader_s_belief_sets_the_headroom() {
    use ceiling::{Best, Ceiling, EpisodeCeiling, Outcome, WithoutBelief};
    let o = |escorted: bool| Outcome {
        escorted,
        ret: if escorted { 100.0 } else { 0.0 },
        steps: 10,
        false_belief_steps: 0,
    };
    let episode = |a, b, d| EpisodeCeiling {
        key: 0,
        d0: 1,
        omniscient: Best { ret: 110.0, escort: true, states: 1 },
        true_pose: o(a),
        observed: o(b),
        blind: o(false),
        reactive: o(d),
        memoryless: o(false),
        front_pose: o(false),
        belief: o(false),
        belief_pose: o(false),
        false_belief_at_start: false,
    };
    let c = Ceiling {
        episodes: vec![
            episode(true, true, true),
            episode(false, false, true),
            episode(true, false, true),
            episode(false, false, false),
        ],
        rejection_rate: 0.0,
    };
    let s = c.summary();
    assert_eq!((s.reactive_escort, s.reactive_return), (0.75, 75.0));
    assert_eq!(s.best_without_belief(), (WithoutBelief::Reactive, 0.75));
    assert_eq!(s.headroom(), 0.25);
    // Ties go to the first in the table's order.
    let tie = Ceiling { episodes: vec![episode(true, true, true), episode(false, false, false)], ..c };
    assert_eq!(tie.summary().best_without_belief().0, WithoutBelief::TruePose);
}
