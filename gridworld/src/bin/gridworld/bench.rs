//! `gridworld bench`: single-core steps/s, ours beside Python MiniGrid measured in the same run.
//! Numbers, not asserts: the table goes into docs/PERFORMANCE.md.

use std::hint::black_box;
use std::time::Instant;

use anyhow::{Context, Result};
use gridworld::task::{BatchEnv, BatchObs, NUM_ACTIONS, PersonFollowing, PersonFollowingConfig};
use gridworld::{Action, Grid, MiniGrid, MiniGridConfig, Object, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_actions(n_actions: u8, seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..1 << 16).map(|_| rng.random_range(0..n_actions)).collect()
}

/// Times `step` in chunks of 1000 until `seconds` pass; returns steps/s.
fn time_loop(seconds: f64, steps_per_call: usize, mut step: impl FnMut(usize)) -> f64 {
    for i in 0..1000 {
        step(i); // warm-up
    }
    let (mut n, t0) = (0usize, Instant::now());
    loop {
        for _ in 0..1000 {
            step(n);
            n += 1;
        }
        let dt = t0.elapsed().as_secs_f64();
        if dt >= seconds {
            return (n * steps_per_call) as f64 / dt;
        }
    }
}

/// MiniGrid-Empty-8x8-v0 as `EmptyEnv(size=8)` builds it: walls around, goal at (6,6), agent at
/// (1,1) facing right, `see_through_walls=True`, `max_steps = 4·8·8`, 7×7 view.
pub fn empty_8x8_steps_per_s(seconds: f64, see_through: bool) -> f64 {
    let mut grid = Grid::new(8, 8);
    grid.wall_border();
    grid.set(6, 6, Some(Object::of(gridworld::Kind::Goal)));
    let start = grid.clone();
    let cfg = MiniGridConfig { view_size: 7, see_through, max_steps: 256 };
    let mut env = MiniGrid::new(grid, Pose::new(1, 1, 0), cfg).unwrap();
    let mut img = vec![0u8; env.image_len()];
    let actions = random_actions(7, 1);
    time_loop(seconds, 1, |i| {
        let o = env.step(Action::from_id(actions[i & 0xFFFF]).unwrap());
        if o.terminated || o.truncated {
            env.grid.clone_from(&start);
            env.agent = Pose::new(1, 1, 0);
            env.carrying = None;
            env.step_count = 0;
        }
        env.observe(&mut img);
        black_box(&img);
    })
}

/// A person-following task with random follower actions (resets included: task v2's winnability
/// check runs in each): one stream stepped directly (`envs == 1`) or a `BatchEnv` of `envs`
/// streams writing into its output buffers.
pub fn person_following_steps_per_s(cfg: PersonFollowingConfig, envs: usize, seconds: f64) -> f64 {
    let actions = random_actions(NUM_ACTIONS as u8, 2);
    if envs == 1 {
        let mut env = PersonFollowing::new(cfg, 0, 0).unwrap();
        time_loop(seconds, 1, |i| {
            let s = env.step(actions[i & 0xFFFF]).unwrap();
            if s.terminated || s.truncated {
                env.reset();
            }
            black_box(env.ego_image());
        })
    } else {
        let mut batch = BatchEnv::new(cfg, envs, 0).unwrap();
        let mut out = BatchObs::new(&cfg, envs);
        let mut acts = vec![0u8; envs];
        time_loop(seconds, envs, |i| {
            for (k, a) in acts.iter_mut().enumerate() {
                *a = actions[(i * envs + k) & 0xFFFF];
            }
            batch.step(&acts, &mut out).unwrap();
            black_box(&out.obs.ego_image);
        })
    }
}

/// Python MiniGrid's steps/s for `env_id`, measured by `python/bench_minigrid.py`.
fn python_steps_per_s(env_id: &str, seconds: f64) -> Result<(f64, String)> {
    let out =
        gridworld::reference::run_script("bench_minigrid.py", &[env_id, &seconds.to_string()], Vec::new())
            .map_err(anyhow::Error::msg)?;
    let v: serde_json::Value =
        serde_json::from_slice(&out).context("parsing the Python benchmark's output")?;
    let sps = v["steps_per_s"].as_f64().context("steps_per_s missing")?;
    Ok((sps, v["minigrid"].as_str().unwrap_or("?").to_string()))
}

/// Prints the benchmark table (markdown).
pub fn run(seconds: f64, with_python: bool) -> Result<()> {
    let python = if with_python {
        eprintln!("measuring Python MiniGrid-Empty-8x8-v0 for {seconds} s ...");
        Some(python_steps_per_s("MiniGrid-Empty-8x8-v0", seconds)?)
    } else {
        None
    };
    eprintln!("measuring gridworld ...");
    let empty = empty_8x8_steps_per_s(seconds, true);
    let empty_occluded = empty_8x8_steps_per_s(seconds, false);
    let pf = PersonFollowingConfig::default();
    let pf1 = person_following_steps_per_s(pf, 1, seconds);
    let pf64 = person_following_steps_per_s(pf, 64, seconds);
    let preset = |name: &str| PersonFollowingConfig::preset(name).expect("a preset");
    let v2: Vec<(&str, f64)> = ["pf9-v2", "pf13-v2"]
        .into_iter()
        .map(|name| (name, person_following_steps_per_s(preset(name), 1, seconds)))
        .collect();
    let base = python.as_ref().map(|p| p.0);
    let ratio = |x: f64| base.map_or("—".to_string(), |b| format!("{:.0}×", x / b));
    println!("| environment | implementation | steps/s (one core) | vs MiniGrid Python |");
    println!("|---|---|---:|---:|");
    if let Some((sps, ver)) = &python {
        println!("| Empty-8x8, 7×7 view | MiniGrid {ver} (Python, gym.make) | {sps:.0} | 1× |");
    }
    println!("| Empty-8x8, 7×7 view | gridworld | {empty:.0} | {} |", ratio(empty));
    println!(
        "| Empty-8x8, 7×7 view, occluded (flood fill) | gridworld | {empty_occluded:.0} | {} |",
        ratio(empty_occluded)
    );
    println!("| PersonFollowing-9x9, 5×5 views, 1 stream | gridworld | {pf1:.0} | — |");
    println!("| PersonFollowing-9x9, 5×5 views, batch of 64 | gridworld | {pf64:.0} | — |");
    for (name, sps) in v2 {
        println!("| {name} (task v2, winnable draws only), 1 stream | gridworld | {sps:.0} | — |");
    }
    println!();
    println!(
        "Goals: ≥ 100× MiniGrid Python on Empty-8x8; ≥ 500 k steps/s for PersonFollowing-9x9 on one core."
    );
    Ok(())
}
