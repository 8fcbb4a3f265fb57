//! `gridworld ceiling`: the exact ceiling table of a task (SPEC §2, amended 2026-12-19).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use gridworld::task::ceiling::{CSV_HEADER, Ceiling, WithoutBelief, ceiling};
use gridworld::task::{PersonFollowingConfig, Split};

/// What `gridworld ceiling` was asked for.
pub struct Options<'a> {
    pub task: &'a str,
    pub overrides: &'a [String],
    pub episodes: usize,
    pub seed: u64,
    pub split: Split,
    pub threads: usize,
    pub json: bool,
    pub csv: Option<&'a Path>,
}

pub fn run(o: Options) -> Result<()> {
    let Options { task, overrides, episodes, seed, split, threads, json, csv } = o;
    let cfg = PersonFollowingConfig::resolve(task, overrides).map_err(anyhow::Error::msg)?;
    let threads =
        if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
    let t0 = Instant::now();
    let c = ceiling(cfg, episodes, seed, split, threads).context("drawing the evaluation episodes")?;
    let seconds = t0.elapsed().as_secs_f64();
    let mut name =
        if overrides.is_empty() { task.to_string() } else { format!("{task} {}", overrides.join(" ")) };
    if split != Split::Eval {
        name += &format!(" ({split:?} streams)");
    }
    print!("{}", table(&name, &c, seconds));
    if let Some(path) = csv {
        write_csv(path, &c).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if json {
        let s = c.summary();
        let line = serde_json::json!({
            "task": name,
            "episodes": s.episodes,
            "omniscient_escort": s.omniscient_escort,
            "scripted_true_pose": s.true_pose_escort,
            "scripted_observed": s.observed_escort,
            "scripted_blind": s.blind_escort,
            "scripted_reactive": s.reactive_escort,
            "omniscient_return": s.omniscient_return,
            "scripted_true_pose_return": s.true_pose_return,
            "scripted_observed_return": s.observed_return,
            "scripted_blind_return": s.blind_return,
            "scripted_reactive_return": s.reactive_return,
            "best_without_belief": s.best_without_belief().0.key(),
            "headroom": s.headroom(),
            "rejection_rate": c.rejection_rate,
        });
        println!("{line}");
    }
    Ok(())
}

/// The markdown table of a ceiling.
fn table(name: &str, c: &Ceiling, seconds: f64) -> String {
    let s = c.summary();
    let states: usize = c.episodes.iter().map(|e| e.omniscient.states).sum();
    let rows = [
        ("omniscient (exhaustive search)", s.omniscient_escort, s.omniscient_return),
        (WithoutBelief::TruePose.label(), s.true_pose_escort, s.true_pose_return),
        (WithoutBelief::Observed.label(), s.observed_escort, s.observed_return),
        ("(c) scripted, nothing of the leader", s.blind_escort, s.blind_return),
        (WithoutBelief::Reactive.label(), s.reactive_escort, s.reactive_return),
    ];
    let mut out = format!(
        "task {name}: {} evaluation episodes, {:.1} % of draws rejected as unwinnable, {states} states searched in {seconds:.1} s\n\n",
        s.episodes,
        100.0 * c.rejection_rate
    );
    out += "| follower | escort rate | mean return |\n|---|---:|---:|\n";
    for (label, rate, ret) in rows {
        out += &format!("| {label} | {:.1} % | {ret:.2} |\n", 100.0 * rate);
    }
    let (best, rate) = s.best_without_belief();
    out += &format!(
        "\nbest follower without the leader's belief: {} at {:.1} %; headroom (ceiling − best) {:.1} points\n",
        best.label(),
        100.0 * rate,
        100.0 * s.headroom()
    );
    out
}

fn write_csv(path: &Path, c: &Ceiling) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(CSV_HEADER)?;
    for (i, e) in c.episodes.iter().enumerate() {
        let b = |v: bool| u8::from(v).to_string();
        w.write_record([
            i.to_string(),
            format!("{:016x}", e.key),
            e.d0.to_string(),
            b(e.omniscient.escort),
            format!("{:.4}", e.omniscient.ret),
            b(e.true_pose.escorted),
            format!("{:.4}", e.true_pose.ret),
            b(e.observed.escorted),
            format!("{:.4}", e.observed.ret),
            b(e.blind.escorted),
            format!("{:.4}", e.blind.ret),
            b(e.reactive.escorted),
            format!("{:.4}", e.reactive.ret),
        ])?;
    }
    w.flush()?;
    Ok(())
}
