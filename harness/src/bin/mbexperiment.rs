//! `mbexperiment`: what an experiment of many runs needs beyond one run (see `harness::experiment`).
//! `scripts/experiment` trains the runs and then calls `summarize`.
//!
//! ```sh
//! mbexperiment summarize experiments/fig2b
//! mbexperiment shift --pretrained experiments/fig2b/pretrained --seed 1 --step 4 --out fig2a.png
//! mbexperiment soak-plot --samples soak/default/rss.csv --out soak/default/rss.png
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
    /// RSS over time of a soak run (scripts/soak): one line per process of SAMPLES (a CSV with the
    /// columns t_s, process, pid, rss_mib) as a PNG (or SVG by OUT's extension).
    SoakPlot {
        #[arg(long)]
        samples: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "Resident memory over the soak")]
        title: String,
    },
}

/// One row of scripts/soak's rss.csv.
#[derive(serde::Deserialize)]
struct RssRow {
    t_s: f64,
    process: String,
    rss_mib: f64,
}

fn soak_plot(samples: &std::path::Path, out: &std::path::Path, title: &str) -> anyhow::Result<()> {
    let mut by: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut reader =
        csv::Reader::from_path(samples).with_context(|| format!("reading {}", samples.display()))?;
    for row in reader.deserialize() {
        let r: RssRow = row.with_context(|| format!("a row of {}", samples.display()))?;
        let point = (r.t_s / 60.0, r.rss_mib);
        match by.iter_mut().find(|(p, _)| *p == r.process) {
            Some((_, pts)) => pts.push(point),
            None => by.push((r.process, vec![point])),
        }
    }
    anyhow::ensure!(!by.is_empty(), "{} has no samples", samples.display());
    const PALETTE: [[u8; 3]; 8] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
    ];
    let series: Vec<learner::plot::Series> = by
        .iter()
        .enumerate()
        .map(|(i, (label, points))| learner::plot::Series {
            label,
            points,
            rgb: PALETTE[i % PALETTE.len()],
            dashed: false,
        })
        .collect();
    learner::plot::line_chart(out, title, "minutes", "RSS (MiB)", &series, 1000, 600)
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(())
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
            let cfg = config::RunConfig::load(config.as_deref(), &set).context("reading the run config")?;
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
        Command::SoakPlot { samples, out, title } => soak_plot(&samples, &out, &title)?,
    }
    Ok(())
}
