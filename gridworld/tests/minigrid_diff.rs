//! Differential test against the real Python `minigrid` package (SPEC §1, §9): random layouts
//! with every object kind, random poses, random sequences over all seven actions, view sizes 3, 5
//! and 7, both see-through settings. Every step's image, direction, position, reward and flags
//! must be identical.

use gridworld::layout::Layout;
use gridworld::object::{Color, DOOR_CLOSED, DOOR_LOCKED, DOOR_OPEN, Kind, Object};
use gridworld::replay::{ReplayStep, replay};
use gridworld::{Action, Grid, MiniGridConfig, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CASES: usize = 1200;

fn random_color(rng: &mut ChaCha8Rng) -> Color {
    Color::ALL[rng.random_range(0..6)]
}

fn random_object(rng: &mut ChaCha8Rng) -> Option<Object> {
    let roll = rng.random_range(0..100);
    let c = random_color(rng);
    Some(match roll {
        0..45 => return None,
        45..62 => Object::WALL,
        62..65 => Object::of(Kind::Goal),
        65..68 => Object::of(Kind::Lava),
        68..72 => Object::new(Kind::Floor, c),
        72..79 => Object::new(Kind::Key, c),
        79..84 => Object::new(Kind::Ball, c),
        84..90 => {
            let mut b = Object::new(Kind::Box, c);
            if rng.random_bool(0.6) {
                let k = [Kind::Key, Kind::Ball, Kind::Box][rng.random_range(0..3)];
                b.contains = Some((k, random_color(rng)));
            }
            b
        }
        _ => Object::door(c, [DOOR_OPEN, DOOR_CLOSED, DOOR_LOCKED][rng.random_range(0..3)]),
    })
}

/// A random walled layout with the agent on an empty cell, as text (so the parser is exercised).
fn random_case(rng: &mut ChaCha8Rng) -> (Layout, MiniGridConfig, Vec<Action>) {
    let (w, h) = (rng.random_range(4..=11), rng.random_range(4..=11));
    let mut grid = Grid::new(w, h);
    grid.wall_border();
    for y in 1..h as i32 - 1 {
        for x in 1..w as i32 - 1 {
            grid.set(x, y, random_object(rng));
        }
    }
    let (ax, ay) = (rng.random_range(1..w as i32 - 1), rng.random_range(1..h as i32 - 1));
    grid.set(ax, ay, None);
    let layout = Layout { grid, agent: Some(Pose::new(ax, ay, rng.random_range(0..4))) };
    let layout = Layout::parse(&layout.to_text()).expect("generated layouts parse");
    let cfg = MiniGridConfig {
        view_size: [3, 5, 7][rng.random_range(0..3)],
        see_through: rng.random_bool(0.5),
        max_steps: rng.random_range(5..60),
    };
    let n = rng.random_range(1..70);
    let actions = (0..n)
        .map(|_| {
            // forward twice as often as the rest, so agents travel
            let k = rng.random_range(0..8);
            Action::from_id(if k == 7 { 2 } else { k as u8 }).unwrap()
        })
        .collect();
    (layout, cfg, actions)
}

fn case_json(layout: &Layout, cfg: &MiniGridConfig, actions: &[Action]) -> serde_json::Value {
    let g = &layout.grid;
    let mut cells = Vec::new();
    for y in 0..g.height() as i32 {
        for x in 0..g.width() as i32 {
            if let Some(o) = g.get(x, y) {
                let (ck, cc) = match o.contains {
                    Some((k, c)) => (Some(k as u8), Some(c as u8)),
                    None => (None, None),
                };
                cells.push(serde_json::json!([x, y, o.kind as u8, o.color as u8, o.state, ck, cc]));
            }
        }
    }
    let a = layout.agent.unwrap();
    serde_json::json!({
        "width": g.width(), "height": g.height(), "cells": cells,
        "agent": [a.x, a.y, a.dir], "view": cfg.view_size, "see_through": cfg.see_through,
        "max_steps": cfg.max_steps, "actions": actions.iter().map(|&a| a as u8).collect::<Vec<_>>(),
    })
}

fn show_image(img: &[Vec<[u8; 3]>]) -> String {
    let vs = img.len();
    (0..vs)
        .map(|y| (0..vs).map(|x| format!("{:?}", img[x][y])).collect::<Vec<_>>().join(" "))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Runs the MiniGrid reference on JSON-line cases; one parsed record list per case.
fn run_reference(cases: &[serde_json::Value]) -> Vec<Vec<ReplayStep>> {
    let mut input = Vec::new();
    for c in cases {
        serde_json::to_writer(&mut input, c).unwrap();
        input.push(b'\n');
    }
    let stdout =
        gridworld::reference::run_script("minigrid_ref.py", &[], input).unwrap_or_else(|e| panic!("{e}"));
    let lines: Vec<&str> = std::str::from_utf8(&stdout).unwrap().lines().collect();
    assert_eq!(lines.len(), cases.len(), "one output line per case");
    lines.iter().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn observations_and_steps_match_python_minigrid() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x6d696e69);
    let cases: Vec<_> = (0..CASES).map(|_| random_case(&mut rng)).collect();
    let json: Vec<_> = cases.iter().map(|(l, c, a)| case_json(l, c, a)).collect();
    let reference = run_reference(&json);
    let (mut steps, mut configs) = (0usize, std::collections::BTreeSet::new());
    for (k, ((layout, cfg, actions), want)) in cases.iter().zip(reference).enumerate() {
        let got = replay(layout, *cfg, actions).unwrap();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            if g != w || g.reward.to_bits() != w.reward.to_bits() {
                panic!(
                    "case {k} differs at step {} (action {:?}), view {} see_through {} max_steps {}\nlayout:\n{}\nours: dir {} pos {:?} reward {} term {} trunc {}\n{}\nminigrid: dir {} pos {:?} reward {} term {} trunc {}\n{}",
                    g.step,
                    g.action,
                    cfg.view_size,
                    cfg.see_through,
                    cfg.max_steps,
                    layout.to_text(),
                    g.direction,
                    g.agent_pos,
                    g.reward,
                    g.terminated,
                    g.truncated,
                    show_image(&g.image),
                    w.direction,
                    w.agent_pos,
                    w.reward,
                    w.terminated,
                    w.truncated,
                    show_image(&w.image),
                );
            }
        }
        steps += got.len();
        configs.insert((cfg.view_size, cfg.see_through));
    }
    assert_eq!(configs.len(), 6, "every view size with both see-through settings");
    eprintln!("{} cases, {steps} steps identical to minigrid", cases.len());
}

/// The person-following views are MiniGrid views: `ego_image` is MiniGrid's observation at the
/// follower's pose and `leader_image` MiniGrid's observation at the leader's pose, on the task's
/// map, for both see-through settings, along scripted and random episodes.
#[test]
fn person_following_views_match_python_minigrid() {
    use gridworld::task::{NUM_ACTIONS, PersonFollowing, PersonFollowingConfig, scripted_follower};
    let mut rng = ChaCha8Rng::seed_from_u64(0x7066);
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    for (k, see_through) in [(0u64, true), (1, false), (2, true), (3, false)] {
        let cfg = PersonFollowingConfig {
            see_through,
            size: [9, 11, 9, 15][k as usize],
            rivers: 1 + k as usize % 2,
            ..Default::default()
        };
        let mut env = PersonFollowing::new(cfg, 99, k).unwrap();
        for step in 0..150 {
            let mg = MiniGridConfig { view_size: cfg.view_size, see_through, max_steps: 1000 };
            for (pose, image) in [(env.follower(), env.ego_image()), (env.leader(), env.leader_image())] {
                let layout = Layout { grid: env.grid().clone(), agent: Some(pose) };
                cases.push(case_json(&layout, &mg, &[]));
                ours.push(image.to_vec());
            }
            let a = if step % 3 == 0 {
                rng.random_range(0..NUM_ACTIONS as u8)
            } else {
                scripted_follower(&mut env)
            };
            let s = env.step(a).unwrap();
            if s.terminated || s.truncated {
                env.reset();
            }
        }
    }
    let reference = run_reference(&cases);
    for (k, (want, got)) in reference.iter().zip(&ours).enumerate() {
        let vs = want[0].image.len();
        let flat: Vec<u8> = want[0].image.iter().flat_map(|col| col.iter().flatten().copied()).collect();
        assert_eq!(flat.len(), vs * vs * 3);
        assert_eq!(&flat, got, "person-following view {k} differs from minigrid's");
    }
}
