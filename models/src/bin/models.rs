//! `models`: offline pre-training with its quality report, and the models' benchmarks.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use gridworld::task::PersonFollowingConfig;
use models::pretrain::{PretrainConfig, PretrainSizes, run};

#[derive(Parser)]
#[command(name = "models", about = "mindbridge's learning core: pre-training and benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Collect rollouts, train the world model then the bridge, print held-out quality.
    Pretrain {
        // defaults as in `PretrainSizes` (the run config's `[pretrain]` section)
        /// Training exploration tuples.
        #[arg(long, default_value_t = PretrainSizes::default().tuples)]
        tuples: usize,
        /// Held-out exploration tuples (the quality report).
        #[arg(long, default_value_t = PretrainSizes::default().held_out)]
        held_out: usize,
        /// World-model updates (the learning-rate cosine spans them).
        #[arg(long, default_value_t = PretrainSizes::default().wm_steps)]
        wm_steps: usize,
        /// Bridge updates.
        #[arg(long, default_value_t = PretrainSizes::default().bridge_steps)]
        bridge_steps: usize,
        /// Tuples per world-model update.
        #[arg(long, default_value_t = PretrainSizes::default().batch)]
        batch: usize,
        /// Tuples per bridge update.
        #[arg(long, default_value_t = PretrainSizes::default().bridge_batch)]
        bridge_batch: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// cpu, cuda, cuda:N or auto.
        #[arg(long, default_value = "auto")]
        device: String,
        /// Where to write the weights (world_model.safetensors, bridge.safetensors) and report.md.
        #[arg(long, default_value = "runs/pretrain")]
        out: PathBuf,
        /// libtorch intra-op threads (0: one per core).
        #[arg(long, default_value_t = PretrainSizes::default().threads)]
        threads: usize,
        /// Seconds between progress lines on stderr (0: none).
        #[arg(long, default_value_t = 5.0)]
        progress_every: f64,
        /// Keep the world model's learning rate constant (default: cosine decay 1e-3 → 1e-4 over
        /// the run).
        #[arg(long)]
        constant_lr: bool,
        /// Override a world-model setting, KEY=VALUE (repeatable; keys as in
        /// `WorldModelConfig`, e.g. `--wm trans_hidden=128` or `--wm tau.end=0.25`; the value is read as TOML, else as
        /// a string).
        #[arg(long = "wm", value_name = "KEY=VALUE")]
        wm_overrides: Vec<String>,
        /// Override a bridge setting, KEY=VALUE (repeatable; keys as in `BridgeConfig`, e.g.
        /// `--bridge teacher_every=1`).
        #[arg(long = "bridge", value_name = "KEY=VALUE")]
        bridge_overrides: Vec<String>,
        /// The task: a preset first (`--task pf9-v2`; default pf9-v1), then settings KEY=VALUE
        /// (repeatable; keys as in `PersonFollowingConfig`, e.g. `--task see_through=false`): the
        /// rollouts are collected on that task. A learner given these weights needs the same task
        /// (`--set task=NAME --set task.KEY=VALUE`).
        #[arg(long = "task", value_name = "KEY=VALUE")]
        task_overrides: Vec<String>,
        /// Load this trained world model (a `world_model.safetensors` of an earlier output, made
        /// with the same `--wm` settings) instead of training one, and train only the bridge on
        /// it: a bridge variant beside the same world model (`--bridge pose_tokens=false`, the
        /// `sb-plan` control). The output holds the world model unchanged.
        #[arg(long = "world-model", value_name = "FILE")]
        world_model: Option<PathBuf>,
    },
    /// Decision-time latency of the belief providers and the exact bridge; updates/s.
    Bench {
        #[arg(long, default_value = "cpu")]
        device: String,
        /// libtorch intra-op threads (1: one core, as actors run).
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Repetitions per measurement (the median is reported).
        #[arg(long, default_value_t = 30)]
        reps: usize,
        /// A `models pretrain` output folder whose trained weights to use.
        #[arg(long)]
        weights: Option<PathBuf>,
    },
}

fn main() -> Result<()> {
    models::device::keep_freed_memory();
    match Cli::parse().command {
        Cmd::Pretrain {
            tuples,
            held_out,
            wm_steps,
            bridge_steps,
            batch,
            bridge_batch,
            seed,
            device,
            out,
            threads,
            progress_every,
            constant_lr,
            wm_overrides,
            bridge_overrides,
            task_overrides,
            world_model,
        } => {
            let device = models::device::parse(&device).map_err(anyhow::Error::msg)?;
            let sizes = PretrainSizes {
                tuples,
                held_out,
                wm_steps,
                batch,
                bridge_steps,
                bridge_batch,
                threads,
                ..PretrainSizes::default()
            };
            tch::set_num_threads(sizes.resolved_threads() as i32);
            let cfg = PretrainConfig {
                sizes,
                seed,
                device,
                progress_every_s: progress_every,
                world_model_from: world_model,
                bridge: config::overrides::with_overrides(
                    &models::bridge::BridgeConfig::default(),
                    &bridge_overrides,
                )
                .map_err(|e| anyhow::anyhow!("--bridge: {e}"))?,
                world_model: models::world_model::WorldModelConfig {
                    lr_decay_steps: if constant_lr { 0 } else { wm_steps as u64 },
                    ..Default::default()
                }
                .with_overrides(&wm_overrides)
                .map_err(|e| anyhow::anyhow!("--wm: {e}"))?,
                task: {
                    // A leading `--task NAME` names a preset; the KEY=VALUE overrides apply to it.
                    let (base, overrides) = PersonFollowingConfig::from_specs(&task_overrides)
                        .map_err(|e| anyhow::anyhow!("--task: {e}"))?;
                    config::overrides::with_overrides(&base, overrides)
                        .map_err(|e| anyhow::anyhow!("--task: {e}"))?
                },
            };
            cfg.task.validate().map_err(|e| anyhow::anyhow!("--task: {e}"))?;
            let report = run(&cfg).context("pre-training")?;
            println!("{}", report.table());
            println!(
                "data: {} + {} tuples in {:.0} s; world model: {} updates of {} in {:.0} s; bridge: {} updates of {} in {:.0} s; held-out report in {:.0} s; {} thread(s), device {:?}",
                tuples,
                held_out,
                report.seconds_data,
                wm_steps,
                batch,
                report.seconds_wm,
                bridge_steps,
                bridge_batch,
                report.seconds_bridge,
                report.seconds_report,
                tch::get_num_threads(),
                device
            );
            for path in report.save(&out).with_context(|| format!("saving into {}", out.display()))? {
                println!("wrote {}", path.display());
            }
            for goal in report.unmet_goals() {
                println!("quality goal not met: {goal}");
            }
            if report.restarts > 0 {
                println!("the world model restarted {} time(s) after a collapsed start", report.restarts);
            }
            Ok(())
        }
        Cmd::Bench { device, threads, reps, weights } => {
            let device = models::device::parse(&device).map_err(anyhow::Error::msg)?;
            tch::set_num_threads(threads as i32);
            println!("{}", models::bench::run(device, reps, weights.as_deref()).context("benchmarking")?);
            println!("device {device:?}, {threads} libtorch thread(s), median of {reps} runs");
            Ok(())
        }
    }
}
