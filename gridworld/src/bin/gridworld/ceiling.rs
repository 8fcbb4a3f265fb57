//! `gridworld ceiling`: the exact ceiling table of a task (SPEC §2, amended 2026-12-19).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use gridworld::task::ceiling::{CSV_HEADER, Ceiling, EpisodeCeiling, Outcome, WithoutBelief, ceiling};
use gridworld::task::{PersonFollowingConfig, Split, Witness};

/// Whether a task has v3's rules, whose followers the table and the JSON line add.
fn is_v3(cfg: &PersonFollowingConfig) -> bool {
    cfg.leader_searches || cfg.witness == Witness::Leader
}

/// v3's followers: label, JSON name and how to pick each one's outcome.
type Pick = fn(&EpisodeCeiling) -> Outcome;
const V3_FOLLOWERS: [(&str, &str, Pick); 8] = [
    ("(a) scripted, leader's true pose", "true_pose", |e| e.true_pose),
    ("(b) scripted, what it observes", "observed", |e| e.observed),
    ("(c) scripted, nothing of the leader", "blind", |e| e.blind),
    ("(d) scripted, reactive (memoryless)", "reactive", |e| e.reactive),
    ("memoryless, its current view only, exploring", "memoryless", |e| e.memoryless),
    ("in front of the leader's true pose", "front_pose", |e| e.front_pose),
    ("(e) told the leader's belief, observed pose", "belief", |e| e.belief),
    ("(e') told the leader's belief and true pose", "belief_pose", |e| e.belief_pose),
];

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
    if is_v3(&cfg) {
        print!("{}", v3_table(&c));
    }
    if let Some(path) = csv {
        write_csv(path, &c).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if json {
        let s = c.summary();
        let mut line = serde_json::json!({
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
            "seconds": seconds,
        });
        if is_v3(&cfg) {
            let map = line.as_object_mut().expect("an object");
            for (_, key, pick) in &V3_FOLLOWERS {
                let f = c.false_belief_split(*pick);
                let n = c.episodes.len().max(1) as f64;
                let escort = c.episodes.iter().filter(|e| pick(e).escorted).count() as f64 / n;
                let ret = c.episodes.iter().map(|e| pick(e).ret).sum::<f64>() / n;
                map.insert(
                    format!("v3_{key}"),
                    serde_json::json!({
                        "escort": escort,
                        "return": ret,
                        "false_belief_share": f.share,
                        "episodes_with_false_belief": f.with,
                        "escort_with_false_belief": f.with_escort,
                        "episodes_without_false_belief": f.without,
                        "escort_without_false_belief": f.without_escort,
                    }),
                );
            }
        }
        println!("{line}");
    }
    Ok(())
}

/// v3's table: every scripted follower's escort rate, its share of decisions taken while the
/// leader's belief was false, and its escort rates on episodes with and without such a moment.
fn v3_table(c: &Ceiling) -> String {
    let n = c.episodes.len().max(1) as f64;
    let at_start = c.episodes.iter().filter(|e| e.false_belief_at_start).count();
    let mut out = format!(
        "\nthe leader's belief is false at the start of {at_start} of {} episodes\n\n",
        c.episodes.len()
    );
    out += "| follower | escort rate | mean return | steps with a false belief | escort, episodes with one | escort, episodes without |\n|---|---:|---:|---:|---:|---:|\n";
    for (label, _, pick) in &V3_FOLLOWERS {
        let f = c.false_belief_split(*pick);
        let escort = c.episodes.iter().filter(|e| pick(e).escorted).count() as f64 / n;
        let ret = c.episodes.iter().map(|e| pick(e).ret).sum::<f64>() / n;
        out += &format!(
            "| {label} | {:.1} % | {ret:.2} | {:.1} % | {:.1} % ({}) | {:.1} % ({}) |\n",
            100.0 * escort,
            100.0 * f.share,
            100.0 * f.with_escort,
            f.with,
            100.0 * f.without_escort,
            f.without
        );
    }
    out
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
        let mut row =
            vec![i.to_string(), format!("{:016x}", e.key), e.d0.to_string(), b(e.omniscient.escort)];
        row.push(format!("{:.4}", e.omniscient.ret));
        // the scripted followers in CSV_HEADER's order: escort, then return
        let followers = [
            e.true_pose,
            e.observed,
            e.blind,
            e.reactive,
            e.memoryless,
            e.front_pose,
            e.belief,
            e.belief_pose,
        ];
        for o in followers {
            row.extend([b(o.escorted), format!("{:.4}", o.ret)]);
        }
        row.push(b(e.false_belief_at_start));
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}
