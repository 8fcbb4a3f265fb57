//! `mbexperiment`: what an experiment of many runs needs beyond one run (see `harness::experiment`).
//! `scripts/experiment` trains the runs and then calls `summarize`.
//!
//! ```sh
//! mbexperiment summarize experiments/fig2b
//! ```
//!
//! `summarize` writes `summary.csv`, `fig2b.png` and `fig2b.svg` into the experiment directory,
//! prints each condition's final point as a markdown table to stdout, and warnings to stderr.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(about = "mindbridge experiments: summaries across seeds and conditions (SPEC §7, Fig. 2(b))")]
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
    }
    Ok(())
}
