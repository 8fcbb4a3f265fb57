//! `mbserial`: serial mode, the learner and N actors in one process and one thread, deterministic
//! for a seed (see `harness::serial`). Prints one `SUMMARY {json}` line.
//!
//! ```sh
//! mbserial --actors 2 --set learner.max_env_steps=20000 --run-dir runs/serial
//! ```

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

#[derive(Parser, Debug)]
#[command(about = "mindbridge serial mode: learner and actors in one deterministic process")]
struct Args {
    #[command(flatten)]
    run: config::cli::ConfigArgs,
    /// Run directory (default runs/<run_id>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Actors stepped round-robin.
    #[arg(long, default_value_t = 1)]
    actors: usize,
    /// Log JSON lines instead of text.
    #[arg(long)]
    log_json: bool,
}

fn main() -> anyhow::Result<()> {
    models::device::keep_freed_memory();
    let args = Args::parse();
    node::logging::init(args.log_json);
    let cfg = args.run.load(&[]).context("loading the run config")?;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| PathBuf::from("runs").join(&cfg.run_id));
    let summary = harness::serial::run(&cfg, &run_dir, args.actors.max(1))?;
    println!("SUMMARY {}", serde_json::to_string(&summary)?);
    Ok(())
}
