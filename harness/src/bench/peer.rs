//! Part 5, `mbbench --only peer`: the main job against the tool a user would otherwise pick, in one run of
//! the machine. The peer is Stable-Baselines3's DQN on CPU (`python/bench_sb3_dqn.py`, pinned in
//! `python/requirements.txt`) with our DQN's network (2×256), batch, γ, learning rate, target
//! period and replay ratio (SB3's `train_freq` = batch / `samples_per_insert` env steps per
//! gradient step), on MiniGrid-Empty-8x8 with the flattened image; ours is the main job's phase 2:
//! the real `learner` binary with 2 local `actor` processes over embedded Zenoh, frozen protocol,
//! for the same number of env steps, once per belief condition. Both rates include start-up
//! (SB3's model construction; our processes, Zenoh sessions and libtorch loading) and ours also
//! its greedy evaluations and final checkpoint: the wall time a user waits. The learner's own
//! `summary.json` gives the counts and the loop's time by stage, so nothing here reads a log line.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, bail};
use config::{Protocol, RunConfig};
use learner::run::{RunSummary, SUMMARY_FILE};
use proto::Condition;
use serde_json::json;

use super::report::{Report, say};
use super::{Bench, free_port};

/// What part 5 runs: its flags.
#[derive(Clone, Debug)]
pub struct PeerArgs {
    /// `--peer-steps`: env steps of each run.
    pub steps: u64,
    /// `--peer-pretrained`: a `models pretrain` output (default: stand-ins made here).
    pub pretrained: Option<PathBuf>,
    /// `--peer-beliefs`: our belief conditions, in order.
    pub conditions: Vec<Condition>,
}

/// Part 5: our main job's phase 2 against Stable-Baselines3's DQN at the same replay ratio, one
/// after the other in this run; `--quick` runs 4 000 env steps each.
pub fn run(rep: &mut Report, bench: &Bench, args: &PeerArgs) -> anyhow::Result<()> {
    let steps = if bench.quick { 4_000 } else { args.steps };
    let cfg = bench.config(Protocol::Frozen);
    let bin_dir = std::env::current_exe().context("locating the mbbench executable")?;
    let bin_dir = bin_dir.parent().context("the mbbench executable's folder")?;
    let scratch = tempfile::tempdir().context("making a scratch folder for the phase-2 runs")?;
    let pretrained = pretrained(bin_dir, args.pretrained.as_deref(), &bench.task_name, scratch.path())?;
    let freq = train_freq(&cfg)?;
    eprintln!("peer: Stable-Baselines3 DQN, {steps} env steps ...");
    let mut rows = vec![sb3(&cfg, steps, 1)?];
    let phase2 = Phase2 {
        bin_dir,
        pretrained: &pretrained,
        task: &bench.task_name,
        actors: 2,
        steps,
        scratch: scratch.path(),
    };
    for &condition in &args.conditions {
        eprintln!("peer: our phase 2 ({condition}, 2 local actors), {steps} env steps ...");
        rows.push(mindbridge(&phase2, condition, free_port()?)?);
    }
    let models =
        if args.pretrained.is_some() { "the given pre-trained models" } else { "untrained stand-in models" };
    say!(rep, "## 5. The main job against its peer: env steps/s at equal replay ratio\n");
    say!(
        rep,
        "{steps} env steps each, one after the other. SB3 2.9.2 DQN on CPU (1 torch thread): MiniGrid-Empty-8x8, flattened 7×7×3 image, \
        MLP 2×256, batch {}, γ {}, lr {}, `train_freq` {freq} (= batch / `samples_per_insert` {}), learning from {} env steps, \
        target copy every {} updates. Ours: the `learner` binary with 2 local `actor` processes, frozen protocol, task `{}`, {models}, \
        the same batch, γ, lr, replay ratio and target period, 200-episode greedy evaluations every {} updates and the final checkpoint \
        included. Rates are over the whole wall time, start-up included; \"loop\" is our learner's training loop alone.\n",
        cfg.learner.batch_size,
        cfg.dqn.gamma,
        cfg.dqn.lr,
        cfg.learner.samples_per_insert,
        cfg.learner.min_replay,
        cfg.dqn.target_period,
        bench.task_name,
        cfg.learner.eval_every,
    );
    say!(
        rep,
        "| system | belief | env steps | DQN updates | seconds | env steps/s | updates/s | × SB3 env steps/s | loop updates/s |"
    );
    say!(rep, "|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let base = rows[0].env_steps_per_s();
    for r in &rows {
        let belief = r.condition.map_or("—", Condition::as_str);
        let loop_rate = r.loop_seconds.map_or("—".into(), |l| format!("{:.0}", r.updates as f64 / l));
        say!(
            rep,
            "| {} | {belief} | {} | {} | {:.1} | {:.0} | {:.0} | {:.2} | {loop_rate} |",
            r.system,
            r.env_steps,
            r.updates,
            r.seconds,
            r.env_steps_per_s(),
            r.updates_per_s(),
            r.env_steps_per_s() / base
        );
        let mut v = json!({
            "part": if r.system == "sb3-dqn" { "peer" } else { "system" },
            "system": r.system,
            "env_steps": r.env_steps, "updates": r.updates, "seconds": r.seconds,
            "env_steps_per_s": r.env_steps_per_s(), "updates_per_s": r.updates_per_s(),
        });
        if let Some(c) = r.condition {
            v["belief"] = json!(c.as_str());
            v["loop_seconds"] = json!(r.loop_seconds);
            v["stages_s"] = json!(r.stages.iter().cloned().collect::<std::collections::BTreeMap<_, _>>());
        }
        rep.record(v)?;
    }
    say!(rep);
    for r in &rows[1..] {
        let ratio = r.env_steps_per_s() / base;
        say!(
            rep,
            "`{}`: {:.2}× SB3's env steps/s (goal ≥ 5×).",
            r.condition.map_or("?", Condition::as_str),
            ratio
        );
        rep.record(json!({"part": "ratio", "name": "system_over_sb3_env_steps", "belief": r.condition.map(Condition::as_str), "value": ratio, "goal": 5.0}))?;
    }
    say!(rep, "\nWhere our learner's wall time went (seconds, `summary.json`'s stages):\n");
    let names: Vec<String> =
        rows.get(1).map(|r| r.stages.iter().map(|(k, _)| k.clone()).collect()).unwrap_or_default();
    say!(rep, "| belief | {} |", names.join(" | "));
    say!(rep, "|---|{}", "---:|".repeat(names.len()));
    for r in &rows[1..] {
        let cells: Vec<String> = r.stages.iter().map(|(_, v)| format!("{v:.2}")).collect();
        say!(rep, "| {} | {} |", r.condition.map_or("?", Condition::as_str), cells.join(" | "));
    }
    say!(rep);
    Ok(())
}

/// One row of the peer table.
#[derive(Clone, Debug)]
pub struct PeerRow {
    /// `sb3-dqn` or `mindbridge`.
    pub system: &'static str,
    /// Our belief condition (`None` for the peer).
    pub condition: Option<Condition>,
    pub env_steps: u64,
    pub updates: u64,
    /// Wall seconds, start-up included.
    pub seconds: f64,
    /// Our learner's loop seconds by stage (empty for the peer).
    pub stages: Vec<(String, f64)>,
    /// Our learner's training loop alone, seconds.
    pub loop_seconds: Option<f64>,
}

impl PeerRow {
    pub fn env_steps_per_s(&self) -> f64 {
        self.env_steps as f64 / self.seconds
    }
    pub fn updates_per_s(&self) -> f64 {
        self.updates as f64 / self.seconds
    }
}

/// SB3's gradient steps happen every `train_freq` env steps: our replay ratio, `samples_per_insert`
/// samples drawn per tuple inserted, at our batch size.
pub fn train_freq(cfg: &RunConfig) -> anyhow::Result<u64> {
    let l = &cfg.learner;
    let f = l.batch_size as f64 / l.samples_per_insert;
    if !(f >= 1.0 && f.fract() == 0.0) {
        bail!("batch_size / samples_per_insert = {f} is not a whole number of env steps per update");
    }
    Ok(f as u64)
}

/// Runs the SB3 peer for `steps` env steps with `threads` torch threads.
pub fn sb3(cfg: &RunConfig, steps: u64, threads: usize) -> anyhow::Result<PeerRow> {
    let python = gridworld::reference::python().map_err(anyhow::Error::msg)?;
    let script = gridworld::reference::scripts_dir().join("bench_sb3_dqn.py");
    let (l, d) = (&cfg.learner, &cfg.dqn);
    let args = [
        ("--steps", steps.to_string()),
        ("--threads", threads.to_string()),
        ("--batch", l.batch_size.to_string()),
        ("--gamma", d.gamma.to_string()),
        ("--train-freq", train_freq(cfg)?.to_string()),
        ("--learning-starts", l.min_replay.to_string()),
        ("--lr", d.lr.to_string()),
        ("--target-period", d.target_period.to_string()),
        ("--seed", cfg.seed.to_string()),
    ];
    let mut cmd = Command::new(&python);
    cmd.arg(&script);
    for (k, v) in &args {
        cmd.arg(k).arg(v);
    }
    let out =
        cmd.stderr(Stdio::inherit()).output().with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed ({}): is stable-baselines3 installed? run scripts/setup",
            script.display(),
            out.status
        );
    }
    let line = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(line.trim())
        .with_context(|| format!("reading {}'s JSON line {line:?}", script.display()))?;
    let num = |k: &str| v[k].as_f64().with_context(|| format!("{} printed no {k:?}", script.display()));
    Ok(PeerRow {
        system: "sb3-dqn",
        condition: None,
        env_steps: num("env_steps")? as u64,
        updates: num("updates")? as u64,
        seconds: num("seconds")?,
        stages: Vec::new(),
        loop_seconds: None,
    })
}

/// Where the phase-2 runs get their frozen models: a `models pretrain` output, or stand-ins made
/// here (one update of each model: the speed of phase 2 does not depend on the weights' values,
/// and the shift cache's keys are the observations, not the beliefs).
pub fn pretrained(
    bin_dir: &Path,
    given: Option<&Path>,
    task: &str,
    scratch: &Path,
) -> anyhow::Result<PathBuf> {
    if let Some(dir) = given {
        return Ok(dir.to_path_buf());
    }
    let dir = scratch.join("pretrained");
    let models = bin_dir.join("models");
    let status = Command::new(&models)
        .args(["pretrain", "--tuples", "512", "--held-out", "256", "--wm-steps", "1", "--bridge-steps", "1"])
        .args(["--threads", "1", "--device", "cpu", "--progress-every", "0", "--task", task, "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .with_context(|| format!("running {} (build it: cargo build --release --bins)", models.display()))?;
    if !status.success() {
        bail!("{} pretrain (stand-in models) failed: {status}", models.display());
    }
    Ok(dir)
}

/// What every phase-2 run of the table shares.
#[derive(Clone, Debug)]
pub struct Phase2<'a> {
    /// The folder holding the `learner` and `actor` binaries.
    pub bin_dir: &'a Path,
    pub pretrained: &'a Path,
    pub task: &'a str,
    pub actors: usize,
    pub steps: u64,
    /// Where the run directories and logs go.
    pub scratch: &'a Path,
}

/// Runs the main job's phase 2: the `learner` binary with `p.actors` local actors for `p.steps`
/// env steps, belief `belief`, on loopback port `port`.
pub fn mindbridge(p: &Phase2, condition: Condition, port: u16) -> anyhow::Result<PeerRow> {
    let Phase2 { bin_dir, pretrained, task, actors, steps, scratch } = p.clone();
    let run_dir = scratch.join(format!("phase2-{condition}"));
    let learner = bin_dir.join("learner");
    let sets = [
        format!("run_id=\"bench-{condition}\""),
        format!("condition=\"{condition}\""),
        format!("task=\"{task}\""),
        format!("learner.pretrained={:?}", pretrained.display().to_string()),
        format!("learner.max_env_steps={steps}"),
        "learner.max_seconds=0".to_string(),
    ];
    let mut cmd = Command::new(&learner);
    cmd.arg("--actors").arg(actors.to_string()).arg("--fresh").arg("--run-dir").arg(&run_dir);
    cmd.arg("--listen").arg(format!("tcp/127.0.0.1:{port}"));
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    let log_path = scratch.join(format!("phase2-{condition}.log"));
    let log = std::fs::File::create(&log_path)?;
    let t0 = Instant::now();
    let status =
        cmd.stdout(log.try_clone()?).stderr(log).status().with_context(|| {
            format!("running {} (build it: cargo build --release --bins)", learner.display())
        })?;
    let seconds = t0.elapsed().as_secs_f64();
    if !status.success() {
        bail!("the learner failed ({status}); its log: {}", log_path.display());
    }
    let path = run_dir.join(SUMMARY_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let s: RunSummary = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(PeerRow {
        system: "mindbridge",
        condition: Some(s.condition),
        env_steps: s.env_steps,
        updates: s.dqn_updates,
        seconds,
        stages: s.stages.into_iter().collect(),
        loop_seconds: Some(s.loop_seconds),
    })
}
