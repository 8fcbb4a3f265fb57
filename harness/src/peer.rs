//! `mbbench --only peer`: the main job against the tool a user would otherwise pick, in one run of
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
use config::RunConfig;
use learner::run::{RunSummary, SUMMARY_FILE};

/// One row of the peer table.
#[derive(Clone, Debug)]
pub struct PeerRow {
    /// `sb3-dqn` or `mindbridge`.
    pub system: &'static str,
    /// Our belief condition (`None` for the peer).
    pub belief: Option<String>,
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
        belief: None,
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
pub fn mindbridge(p: &Phase2, belief: &str, port: u16) -> anyhow::Result<PeerRow> {
    let Phase2 { bin_dir, pretrained, task, actors, steps, scratch } = p.clone();
    let run_dir = scratch.join(format!("phase2-{belief}"));
    let learner = bin_dir.join("learner");
    let sets = [
        format!("run_id=\"bench-{belief}\""),
        format!("condition=\"{belief}\""),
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
    let log_path = scratch.join(format!("phase2-{belief}.log"));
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
        belief: Some(s.condition.to_string()),
        env_steps: s.env_steps,
        updates: s.dqn_updates,
        seconds,
        stages: s.stages.into_iter().collect(),
        loop_seconds: Some(s.loop_seconds),
    })
}
