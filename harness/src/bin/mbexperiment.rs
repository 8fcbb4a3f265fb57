//! `mbexperiment`: what an experiment of many runs needs beyond one run (see `harness::experiment`).
//! `scripts/experiment` trains the runs and then calls `summarize`.
//!
//! ```sh
//! mbexperiment summarize experiments/fig2b
//! mbexperiment shift --pretrained experiments/fig2b/pretrained --seed 1 --step 4 --out fig2a.png
//! ```
//!
//! `summarize` writes `summary.csv`, `fig2b.png` and `fig2b.svg` into the experiment directory,
//! prints each condition's final point as a markdown table to stdout, and warnings to stderr.
//! `shift` draws Fig. 2(a) (`harness::shift_figure`): one perspective shift of the frozen models
//! at a reproducible state, as a PNG, with its numbers in a JSON file beside it and on stdout.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use harness::shift_figure;
use models::belief::Condition;

#[derive(Parser, Debug)]
#[command(
    about = "mindbridge experiments: summaries across seeds and conditions (SPEC §7, Fig. 2(b)) and the picture of one perspective shift (Fig. 2(a))"
)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Medians across seeds with 95 % bootstrap intervals of EXPERIMENT_DIR/runs/<condition>-s<seed>/eval.csv:
    /// summary.csv, fig2b.png and fig2b.svg in EXPERIMENT_DIR, and the final points as a markdown table.
    Summarize {
        /// The experiment directory (scripts/experiment NAME writes experiments/NAME).
        experiment_dir: PathBuf,
    },
    /// Fig. 2(a): one perspective shift of a `models pretrain` output as a PNG (the global state, the
    /// follower's view, b_0, the planned actions, b̂_t over t, decoded b̂_n beside the true leader
    /// view), and its numbers as JSON beside it (OUT with the extension .json) and on stdout.
    Shift {
        /// A `models pretrain --out DIR` folder (world_model.safetensors, bridge.safetensors); only read.
        #[arg(long, value_name = "DIR")]
        pretrained: PathBuf,
        /// Seed of the task's reset (stream 0).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Moves of the scripted follower before the shift (the episode must still run then).
        #[arg(long, default_value_t = 4)]
        step: u32,
        /// Whose b̂_t to draw: sb (the bridge) or reference (the rollout without it).
        #[arg(long, default_value_t = Condition::Sb)]
        belief: Condition,
        /// The PNG to write.
        #[arg(long, default_value = "fig2a.png")]
        out: PathBuf,
        /// Run config whose [task], [world_model] and [bridge] made the weights (default: the defaults,
        /// which `models pretrain` uses).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override a config key, e.g. --set world_model.hidden=128 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    node::logging::init(false);
    match args.command {
        Command::Summarize { experiment_dir } => {
            let (summary, written) = harness::experiment::summarize(&experiment_dir)
                .with_context(|| format!("summarizing the experiment {}", experiment_dir.display()))?;
            for warning in &summary.warnings {
                eprintln!("warning: {warning}");
            }
            print!("{}", summary.markdown());
            for path in [&written.csv, &written.png, &written.svg] {
                eprintln!("wrote {}", path.display());
            }
        }
        Command::Shift { pretrained, seed, step, belief, out, config, set } => {
            let cfg = node::RunConfig::load(config.as_deref(), &set).context("reading the run config")?;
            let device = tch::Device::Cpu;
            let models = shift_figure::load_pretrained(&cfg, &pretrained, device)?;
            let scene = shift_figure::scene(&models.models(), cfg.task, seed, step, belief, device)?;
            shift_figure::draw(&scene, &out)?;
            let numbers = scene.numbers();
            let sidecar = out.with_extension("json");
            let json = serde_json::to_string_pretty(&numbers)? + "\n";
            models::fsio::write_atomic(&sidecar, json.as_bytes())
                .with_context(|| format!("writing {}", sidecar.display()))?;
            println!("{}", serde_json::to_string(&numbers)?);
            eprintln!("wrote {} and {}", out.display(), sidecar.display());
        }
    }
    Ok(())
}
