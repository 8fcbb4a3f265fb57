//! How much of the follower's next view o_{t+1} its current view o_t does not show: the share of
//! next-view cells whose world cell lay outside the view window at t (turns rotate the window),
//! and of those the ones that are not walls. It bounds what any model of o_{t+1} given o_t can
//! know (docs/RESULTS.md). Run: `cargo run --release -p gridworld --example new_cells`.

use gridworld::task::*;
use gridworld::view::{view_to_world, world_to_view};
use rand::{Rng, SeedableRng};
fn main() {
    let cfg = PersonFollowingConfig::default();
    let mut env = PersonFollowing::new(cfg, 1_000_003, 0).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let vs = cfg.view_size;
    let (mut total, mut new, mut new_nonwall) = (0usize, 0usize, 0usize);
    for _ in 0..8000 {
        let before = env.follower();
        let a = if rng.random_bool(0.5) { scripted_follower(&mut env) } else { rng.random_range(0..4) };
        let s = env.step(a).unwrap();
        let after = env.follower();
        let img = env.ego_image().to_vec();
        for vx in 0..vs as i32 {
            for vy in 0..vs as i32 {
                let (x, y) = view_to_world(after, vs, vx, vy);
                let (px, py) = world_to_view(before, vs, x, y);
                total += 1;
                let seen = (0..vs as i32).contains(&px) && (0..vs as i32).contains(&py);
                if !seen {
                    new += 1;
                    let id = img[((vx as usize) * vs + vy as usize) * 3];
                    if id != 2 {
                        new_nonwall += 1;
                    }
                }
            }
        }
        if s.terminated || s.truncated {
            env.reset();
        }
    }
    println!(
        "cells {total}, new {:.2} %, new and not wall {:.2} %",
        100.0 * new as f64 / total as f64,
        100.0 * new_nonwall as f64 / total as f64
    );
}
