//! One rendered person-following episode.

use std::path::Path;

use anyhow::{Context, Result, bail};
use gridworld::render::{RenderOptions, render_person_following, save_gif, save_png_strip};
use gridworld::task::{NUM_ACTIONS, PersonFollowing, PersonFollowingConfig, scripted_follower};
use obs::End;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::FollowerKind;

/// Plays one episode from `seed` and writes it to `out` (.gif, or .png as a strip). Returns a
/// one-line summary.
pub fn render_episode(
    cfg: PersonFollowingConfig,
    seed: u64,
    follower: FollowerKind,
    out: &Path,
) -> Result<String> {
    let mut env = PersonFollowing::new(cfg, seed, 0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xf011);
    let opts = RenderOptions::default();
    let mut frames = vec![render_person_following(&env, &opts)];
    let last = loop {
        let a = match follower {
            FollowerKind::Scripted => scripted_follower(&mut env),
            FollowerKind::Random => rng.random_range(0..NUM_ACTIONS as u8),
        };
        let s = env.step(a)?;
        frames.push(render_person_following(&env, &opts));
        if s.terminated || s.truncated {
            break s;
        }
    };
    match out.extension().and_then(|e| e.to_str()) {
        Some("gif") => save_gif(&frames, 25, out),
        Some("png") => save_png_strip(&frames, out),
        _ => bail!("{}: the output must end in .gif or .png", out.display()),
    }
    .with_context(|| format!("writing {}", out.display()))?;
    Ok(format!("{} steps, return {:.2}, {}", env.step_count(), env.episode_return(), last.end.describe()))
}

/// Mean return, escorted fraction and mean length of `episodes` episodes of one follower.
pub struct Evaluation {
    pub mean_return: f64,
    pub escorted: f64,
    pub lost: f64,
    pub mean_steps: f64,
}

/// Plays `episodes` episodes from `seed` with `follower`.
pub fn evaluate(
    cfg: PersonFollowingConfig,
    seed: u64,
    follower: FollowerKind,
    episodes: usize,
) -> Result<Evaluation> {
    let mut env = PersonFollowing::new(cfg, seed, 1)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xe7a1);
    let (mut ret, mut escorted, mut lost, mut steps) = (0.0, 0usize, 0usize, 0u64);
    for _ in 0..episodes {
        loop {
            let a = match follower {
                FollowerKind::Scripted => scripted_follower(&mut env),
                FollowerKind::Random => rng.random_range(0..NUM_ACTIONS as u8),
            };
            let s = env.step(a)?;
            if s.terminated || s.truncated {
                ret += env.episode_return();
                steps += env.step_count() as u64;
                escorted += (s.end == End::Escorted) as usize;
                lost += (s.end == End::Lost) as usize;
                env.reset();
                break;
            }
        }
    }
    let n = episodes as f64;
    Ok(Evaluation {
        mean_return: ret / n,
        escorted: escorted as f64 / n,
        lost: lost as f64 / n,
        mean_steps: steps as f64 / n,
    })
}
