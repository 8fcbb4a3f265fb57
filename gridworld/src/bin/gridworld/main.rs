//! `gridworld`: replay layouts (MiniGrid-exact JSON), render layouts and person-following
//! episodes, benchmark against Python MiniGrid, and the demo that README's main command runs.

mod bench;
mod ceiling;
mod episode;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use gridworld::layout::Layout;
use gridworld::render::{Marker, RenderOptions, render, view_cells};
use gridworld::replay::{parse_actions, replay};
use gridworld::task::{PersonFollowingConfig, Split};
use gridworld::{MiniGrid, MiniGridConfig};

#[derive(Parser)]
#[command(name = "gridworld", about = "MiniGrid-exact gridworld and the person-following task")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

/// Which follower drives a rendered person-following episode.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FollowerKind {
    /// Follows the local plan towards the leader's estimated pose.
    Scripted,
    /// Uniformly random actions.
    Random,
}

/// `--split` of `gridworld ceiling`.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum SplitArg {
    Eval,
    Train,
    Any,
}

#[derive(Subcommand)]
enum Cmd {
    /// Replay actions on a text layout; prints one JSON object per step (the first is the reset).
    Replay {
        #[arg(long)]
        layout: PathBuf,
        #[arg(long, default_value_t = 7)]
        view: usize,
        #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
        see_through: bool,
        #[arg(long, default_value_t = 100)]
        max_steps: u32,
        /// Comma-separated action ids 0-6 (left right forward pickup drop toggle done).
        #[arg(long, default_value = "")]
        actions: String,
    },
    /// Render a layout (PNG) or a person-following episode (GIF, or a PNG strip).
    Render {
        /// A text layout to draw, with its agent's view highlighted.
        #[arg(long, conflicts_with = "task")]
        layout: Option<PathBuf>,
        /// Render an episode of this task instead.
        #[arg(long, value_parser = ["person-following"])]
        task: Option<String>,
        #[arg(long, default_value_t = 7)]
        view: usize,
        #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
        see_through: bool,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 9)]
        size: usize,
        #[arg(long, value_enum, default_value_t = FollowerKind::Scripted)]
        follower: FollowerKind,
        /// Output file: .png (a layout, or an episode strip) or .gif (an episode).
        #[arg(long)]
        out: PathBuf,
    },
    /// Steps/s of Empty-8x8 and PersonFollowing-9x9 on one core, beside Python MiniGrid.
    Bench {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Skip the Python MiniGrid measurement.
        #[arg(long)]
        no_python: bool,
    },
    /// The exact ceiling of a task over its evaluation episodes (SPEC §2): an omniscient follower
    /// by exhaustive search over the joint state, beside scripted followers told (a) the leader's
    /// true pose, (b) what they observe, (c) nothing about the leader, and (d) a memoryless
    /// reactive follower on its current view only.
    Ceiling {
        /// A task preset: pf9-v1, pf9-v2, pf11-v2, pf13-v2, pf9-v3, pf11-v3, pf13-v3.
        #[arg(long, default_value = "pf9-v1")]
        task: String,
        /// Override a task setting, KEY=VALUE (repeatable), e.g. `--set lost_limit=8`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Evaluation episodes (the learner's evaluation plays the same ones).
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        /// The evaluation seed (the learner's `learner.eval_seed`).
        #[arg(long, default_value_t = gridworld::task::split::EVAL_SEED)]
        seed: u64,
        /// Which streams' first episodes: eval (the evaluation episodes), train, any (the
        /// generator without the held-out rule).
        #[arg(long, value_enum, default_value_t = SplitArg::Eval)]
        split: SplitArg,
        /// Search threads (0: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Also print one JSON line with the rates.
        #[arg(long)]
        json: bool,
        /// Write one row per episode to this CSV file.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
    /// Render a person-following episode to runs/<name>/episode.gif and print the throughput.
    Demo {
        #[arg(long, default_value = "demo")]
        name: String,
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        #[arg(long, value_enum, default_value_t = FollowerKind::Scripted)]
        follower: FollowerKind,
        /// Seconds of the throughput measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Replay { layout, view, see_through, max_steps, actions } => {
            let text = std::fs::read_to_string(&layout)
                .with_context(|| format!("reading layout {}", layout.display()))?;
            let layout_v = Layout::parse(&text).with_context(|| format!("parsing {}", layout.display()))?;
            let actions = parse_actions(&actions).map_err(anyhow::Error::msg)?;
            let cfg = MiniGridConfig { view_size: view, see_through, max_steps };
            let steps =
                replay(&layout_v, cfg, &actions).with_context(|| format!("starting {}", layout.display()))?;
            let mut out = std::io::stdout().lock();
            for s in steps {
                serde_json::to_writer(&mut out, &s)?;
                std::io::Write::write_all(&mut out, b"\n")?;
            }
            Ok(())
        }
        Cmd::Render { layout, task, view, see_through, seed, size, follower, out } => {
            if let Some(path) = layout {
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("reading layout {}", path.display()))?;
                let l = Layout::parse(&text).with_context(|| format!("parsing {}", path.display()))?;
                let cfg = MiniGridConfig { view_size: view, see_through, max_steps: 1 };
                let mut env =
                    MiniGrid::from_layout(&l, cfg).with_context(|| format!("placing {}", path.display()))?;
                let mut img = vec![0; env.image_len()];
                env.observe(&mut img);
                let cells: Vec<_> = view_cells(env.agent, view, env.scratch())
                    .into_iter()
                    .filter(|&(x, y)| env.grid.contains(x, y))
                    .collect();
                let marker = Marker { pose: env.agent, color: gridworld::Color::Red.rgb() };
                let frame = render(&env.grid, &[marker], &cells, &RenderOptions::default());
                frame.save_png(&out)?;
                println!("wrote {}", out.display());
                Ok(())
            } else if task.is_some() {
                let cfg = PersonFollowingConfig { size, ..PersonFollowingConfig::default() };
                let summary = episode::render_episode(cfg, seed, follower, &out)?;
                println!("wrote {} ({summary})", out.display());
                Ok(())
            } else {
                bail!("render needs --layout FILE or --task person-following")
            }
        }
        Cmd::Bench { seconds, no_python } => bench::run(seconds, !no_python),
        Cmd::Ceiling { task, overrides, episodes, seed, split, threads, json, csv } => {
            let split = match split {
                SplitArg::Eval => Split::Eval,
                SplitArg::Train => Split::Train,
                SplitArg::Any => Split::Any,
            };
            let csv = csv.as_deref();
            ceiling::run(ceiling::Options {
                task: &task,
                overrides: &overrides,
                episodes,
                seed,
                split,
                threads,
                json,
                csv,
            })
        }
        Cmd::Demo { name, runs_dir, seed, follower, seconds } => {
            let dir = runs_dir.join(&name);
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("creating run directory {}", dir.display()))?;
            let gif = dir.join("episode.gif");
            let summary = episode::render_episode(PersonFollowingConfig::default(), seed, follower, &gif)?;
            println!("episode: {} ({summary})", gif.display());
            for (label, kind) in [("scripted", FollowerKind::Scripted), ("random", FollowerKind::Random)] {
                let e = episode::evaluate(PersonFollowingConfig::default(), seed, kind, 1000)?;
                println!(
                    "{label:>8} follower over 1000 episodes: mean return {:.2}, escorted {:.1} %, lost {:.1} %, {:.1} steps",
                    e.mean_return,
                    100.0 * e.escorted,
                    100.0 * e.lost,
                    e.mean_steps
                );
            }
            let sps = bench::person_following_steps_per_s(PersonFollowingConfig::default(), 1, seconds);
            let sps16 = bench::person_following_steps_per_s(PersonFollowingConfig::default(), 16, seconds);
            println!(
                "PersonFollowing-9x9 throughput, one core: {:.0} steps/s (1 env), {:.0} steps/s (batch of 16)",
                sps, sps16
            );
            Ok(())
        }
    }
}
