//! `mbexperiment`: what an experiment of many runs needs beyond one run (see `harness::experiment`).
//! `scripts/experiment NAME …` builds the release binaries and calls `run NAME …`
//! (`harness::pipeline`), which trains the runs and then summarizes them; `scripts/summarize-run`
//! calls `summarize-run` (`harness::run_tables`).
//!
//! ```sh
//! mbexperiment run try --smoke --conditions sb,none
//! mbexperiment summarize experiments/fig2b
//! mbexperiment summarize-run runs/NAME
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
use harness::pipeline::{Paths, Plan, Size};
use harness::shift_figure;
use proto::Condition;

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
    /// SPEC §7's protocol end to end (what scripts/experiment NAME runs): phase 1 once, the task's
    /// ceiling, one learner run per seed and condition (seed-major, resumable), then `summarize`,
    /// in experiments/NAME under the current directory. The learner, models and gridworld binaries
    /// are taken from beside this one.
    Run {
        /// 1–40 characters of A–Z a–z 0–9 _ -; names the folder and the runs' run_id.
        name: String,
        /// 2 seeds, a small pre-training and a 6000-step / 60 s budget per run, to try the pipeline.
        #[arg(long, conflicts_with = "smoke")]
        quick: bool,
        /// What CI runs: 1 seed, a tiny pre-training and a 2500-step budget per run.
        #[arg(long)]
        smoke: bool,
        /// Seeds per condition (default 5; --quick 2; --smoke 1).
        #[arg(long)]
        seeds: Option<u64>,
        /// Arms, comma-separated: the paper's conditions sb, perfect, none, reference; the controls
        /// with the same context block for every condition (none-ctx, reference-ctx, perfect-ctx,
        /// sb-ctx) and sb-plan, the bridge without pose tokens (its own phase 1 beside each world
        /// model).
        #[arg(long, value_delimiter = ',', default_value = "sb,perfect,none,reference")]
        conditions: Vec<harness::arm::Arm>,
        /// Phase-1 seeds, each its own world model and bridge; seed s's runs use phase-1 seed
        /// ((s − 1) mod P) + 1.
        #[arg(long, default_value_t = 1)]
        phase1_seeds: u64,
        /// Local actors per run.
        #[arg(long, default_value_t = 2)]
        actors: u32,
        /// A task preset (pf9-v1, the default; pf9-v2, pf11-v2, pf13-v2), given before any
        /// KEY=VALUE variant (e.g. see_through=false), for phase 1, the ceiling and every run.
        #[arg(long, value_name = "PRESET|KEY=VALUE")]
        task: Vec<String>,
        /// Flags for every learner run (after --).
        #[arg(last = true)]
        learner_flags: Vec<String>,
    },
    /// Medians across seeds with 95 % bootstrap intervals of EXPERIMENT_DIR/runs/<condition>-s<seed>/eval.csv:
    /// summary.csv, fig2b.png and fig2b.svg in EXPERIMENT_DIR, and the final points as a markdown table.
    Summarize {
        /// The experiment directory (scripts/experiment NAME writes experiments/NAME).
        experiment_dir: PathBuf,
    },
    /// One run directory's tables as markdown: behaviour episodes of returns.csv by env steps (mean
    /// and median return, escorted share), episodes by end reason, and eval.csv's evaluations.
    SummarizeRun {
        /// A learner run directory (runs/NAME).
        run_dir: PathBuf,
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
        #[arg(long, visible_alias = "belief", default_value_t = Condition::Sb)]
        condition: Condition,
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
    let series: Vec<charts::Series> = by
        .iter()
        .enumerate()
        .map(|(i, (label, points))| charts::Series {
            label,
            points,
            rgb: PALETTE[i % PALETTE.len()],
            dashed: false,
        })
        .collect();
    let chart =
        charts::line_chart(charts::Format::of(out), title, "minutes", "RSS (MiB)", &series, 1000, 600)
            .with_context(|| format!("drawing {}", out.display()))?;
    fsio::write_atomic(out, &chart).with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    node::logging::init(false);
    match args.command {
        Command::Run { name, quick, smoke, seeds, conditions, phase1_seeds, actors, task, learner_flags } => {
            // the arguments after NAME, as commands.log and the resume hint repeat them
            let argv = std::env::args().skip_while(|a| *a != name).skip(1).collect();
            let size = match (quick, smoke) {
                (true, _) => Size::Quick,
                (_, true) => Size::Smoke,
                _ => Size::Full,
            };
            let plan = Plan {
                name,
                size,
                seeds,
                phase1_seeds,
                conditions,
                actors,
                task,
                extra: learner_flags,
                argv,
            };
            let bin = std::env::current_exe().context("locating mbexperiment")?;
            let bin = bin.parent().context("the folder of mbexperiment")?.to_path_buf();
            let root = std::env::current_dir().context("the current directory")?;
            harness::pipeline::run(&plan, &Paths { bin, root })?;
        }
        Command::Summarize { experiment_dir } => harness::experiment::summarize_and_report(&experiment_dir)?,
        Command::SummarizeRun { run_dir } => print!("{}", harness::run_tables::tables(&run_dir)?),
        Command::Shift { pretrained, seed, step, condition, out, config, set } => {
            let cfg = config::RunConfig::load(config.as_deref(), &set).context("reading the run config")?;
            let device = tch::Device::Cpu;
            let models = shift_figure::load_pretrained(&cfg, &pretrained, device)?;
            let scene = shift_figure::scene(&models.models(), cfg.task, seed, step, condition, device)?;
            shift_figure::draw(&scene, &out)?;
            let numbers = scene.numbers();
            let sidecar = out.with_extension("json");
            let json = serde_json::to_string_pretty(&numbers)? + "\n";
            fsio::write_atomic(&sidecar, json.as_bytes())
                .with_context(|| format!("writing {}", sidecar.display()))?;
            println!("{}", serde_json::to_string(&numbers)?);
            eprintln!("wrote {} and {}", out.display(), sidecar.display());
        }
        Command::SoakPlot { samples, out, title } => soak_plot(&samples, &out, &title)?,
    }
    Ok(())
}
