//! An experiment end to end (`mbexperiment run NAME`, what `scripts/experiment NAME` calls after
//! building the release binaries): SPEC §7's protocol for Fig. 2(b).
//!
//! Phase 1, once per phase-1 seed (`--phase1-seeds P`, default 1): `models pretrain --seed p−1`
//! into `experiments/NAME/pretrained` for p = 1 and `pretrained-p<p>` for p ≥ 2, each its own world
//! model and bridge (written to `….partial` and renamed when complete, so that `report.md` means
//! every weight is there); with an `sb-plan` arm, beside each a bridge without pose tokens on the
//! same world model (`pretrained-plan`, `pretrained-plan-p<p>`). Seed s's runs use phase-1 seed
//! ((s − 1) mod P) + 1, so P = 3 spreads 10 seeds 4/3/3. `phase1.md` gathers the reports.
//! Then, once, `gridworld ceiling` over the 200 evaluation episodes into `ceiling.csv`. Phase 2: one
//! `learner` run per seed and arm ([`Arm`]: a condition and its context), seed-major (seed 1 of
//! every arm first, so that a partial experiment already compares them), into
//! `runs/<arm>-s<seed>/`. Last, the summary across seeds ([`crate::experiment::summarize`]).
//!
//! Resumable: a run with a `DONE` marker is skipped, and a run is marked only when its learner
//! exited 0 and its `summary.json` says the budget (not a signal) stopped it. An experiment keeps
//! one budget: its `settings` line must match the next invocation's. The progress bar reads the
//! learner's `status.jsonl` ([`node::status`]), never its log.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use rustix::process::Signal;

use crate::arm::Arm;
use crate::experiment::run_name;

/// How big an experiment is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Size {
    /// The default budget, 5 seeds.
    Full,
    /// `--quick`: 2 seeds, a small phase 1 and 6000 env steps / 60 s per run.
    Quick,
    /// `--smoke` (CI): 1 seed, a tiny phase 1 and 2500 env steps per run.
    Smoke,
}

impl Size {
    /// The number `settings` records (`quick=N`), kept from the shell script so that old
    /// experiments still match.
    fn code(self) -> u8 {
        match self {
            Size::Full => 0,
            Size::Quick => 1,
            Size::Smoke => 2,
        }
    }
    fn default_seeds(self) -> u64 {
        match self {
            Size::Full => 5,
            Size::Quick => 2,
            Size::Smoke => 1,
        }
    }
    fn budget(self) -> &'static [&'static str] {
        match self {
            Size::Full => &[],
            Size::Quick => &[
                "--set",
                "learner.max_env_steps=6000",
                "--set",
                "learner.max_seconds=60",
                "--set",
                "learner.eval_every=250",
            ],
            Size::Smoke => &[
                "--set",
                "learner.max_env_steps=2500",
                "--set",
                "learner.max_seconds=60",
                "--set",
                "learner.eval_every=100",
            ],
        }
    }
    fn pretrain(self) -> &'static [&'static str] {
        match self {
            Size::Full => &[],
            Size::Quick => &[
                "--tuples",
                "4000",
                "--held-out",
                "600",
                "--wm-steps",
                "1200",
                "--batch",
                "64",
                "--bridge-steps",
                "150",
            ],
            Size::Smoke => &[
                "--tuples",
                "1500",
                "--held-out",
                "300",
                "--wm-steps",
                "150",
                "--batch",
                "64",
                "--bridge-steps",
                "20",
            ],
        }
    }
}

/// What `scripts/experiment NAME …` asked for.
#[derive(Clone, Debug)]
pub struct Plan {
    pub name: String,
    pub size: Size,
    pub seeds: Option<u64>,
    /// Phase-1 seeds, each its own world model and bridge (1: one phase 1 for every run).
    pub phase1_seeds: u64,
    pub conditions: Vec<Arm>,
    pub actors: u32,
    /// `--task` values in order: at most one preset (`pf9-v2`) first, then `KEY=VALUE`s.
    pub task: Vec<String>,
    /// Flags passed to every learner run.
    pub extra: Vec<String>,
    /// The invocation's arguments after NAME, for `commands.log`.
    pub argv: Vec<String>,
}

/// The SPEC §7 evaluation episodes of each point (returns are bimodal).
const EVAL_EPISODES: &str = "learner.eval_episodes=200";

/// A task preset's name: `pf9-v1`, `pf13-v2`.
fn is_preset(s: &str) -> bool {
    let Some((grid, version)) = s.strip_prefix("pf").and_then(|r| r.split_once("-v")) else { return false };
    let digits = |t: &str| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit());
    digits(grid) && digits(version)
}

/// The `--task` values as flags of `models pretrain`, of the learner and of `gridworld ceiling`.
struct TaskFlags {
    pretrain: Vec<String>,
    learner: Vec<String>,
    ceiling: Vec<String>,
}

impl TaskFlags {
    fn of(task: &[String]) -> anyhow::Result<TaskFlags> {
        let mut t =
            TaskFlags { pretrain: vec![], learner: vec![], ceiling: vec!["--task".into(), "pf9-v1".into()] };
        for v in task {
            if is_preset(v) {
                ensure!(t.pretrain.is_empty(), "--task {v}: name the preset before any --task KEY=VALUE");
                t.pretrain.extend(["--task".into(), v.clone()]);
                t.learner.extend(["--set".into(), format!("task={v}")]);
                t.ceiling = vec!["--task".into(), v.clone()];
            } else {
                let ok = v.split_once('=').is_some_and(|(k, val)| {
                    !k.is_empty()
                        && k.bytes().all(|b| b.is_ascii_lowercase() || b == b'_' || b == b'.')
                        && !val.is_empty()
                });
                ensure!(
                    ok,
                    "--task needs a preset (pf9-v2) or KEY=VALUE, e.g. --task see_through=false; got {v:?}"
                );
                t.pretrain.extend(["--task".into(), v.clone()]);
                t.learner.extend(["--set".into(), format!("task.{v}")]);
                t.ceiling.extend(["--set".into(), v.clone()]);
            }
        }
        Ok(t)
    }
}

impl Plan {
    /// Checks what the shell script checked: the name, the conditions.
    pub fn validate(&self) -> anyhow::Result<()> {
        let ok = (1..=40).contains(&self.name.len())
            && self.name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        ensure!(
            ok,
            "experiment NAME {:?} must be 1–40 characters of A–Z a–z 0–9 _ - (it names the folder and the runs' run_id)",
            self.name
        );
        ensure!(!self.conditions.is_empty(), "--conditions is empty: name some of sb,perfect,none,reference");
        for (i, c) in self.conditions.iter().enumerate() {
            ensure!(!self.conditions[..i].contains(c), "--conditions names {c} twice");
        }
        ensure!(self.seeds != Some(0), "--seeds must be a positive integer");
        ensure!(self.phase1_seeds > 0, "--phase1-seeds must be a positive integer");
        ensure!(self.actors > 0, "--actors must be a positive integer");
        TaskFlags::of(&self.task).map(|_| ())
    }

    fn seeds(&self) -> u64 {
        self.seeds.unwrap_or(self.size.default_seeds())
    }

    /// The runs in the order they are trained: seed-major.
    pub fn runs(&self) -> Vec<(Arm, u64)> {
        (1..=self.seeds()).flat_map(|s| self.conditions.iter().map(move |&c| (c, s))).collect()
    }

    /// The phase-1 seed (1 ..= `phase1_seeds`) whose models seed `seed`'s runs use.
    pub fn phase1_of(&self, seed: u64) -> u64 {
        (seed.max(1) - 1) % self.phase1_seeds.max(1) + 1
    }

    /// Whether some arm needs the bridge without pose tokens.
    fn needs_plan_bridge(&self) -> bool {
        self.conditions.iter().any(|a| a.plan_bridge)
    }

    /// The learner flags every run of this experiment shares (the budget, then the task).
    fn learner_budget(&self) -> Vec<String> {
        let mut v: Vec<String> = self.size.budget().iter().map(|s| s.to_string()).collect();
        v.extend(["--set".into(), EVAL_EPISODES.into()]);
        v
    }

    /// The `settings` line: one experiment, one budget (spelled as the shell script spelled it).
    pub fn settings(&self) -> anyhow::Result<String> {
        let task = TaskFlags::of(&self.task)?;
        let pretrain = if self.size.pretrain().is_empty() {
            "(defaults)".into()
        } else {
            self.size.pretrain().join(" ")
        };
        let with = |v: &[String]| if v.is_empty() { String::new() } else { format!(" {}", v.join(" ")) };
        // one phase-1 seed says nothing, so that experiments from before the flag still match
        let phase1 = match self.phase1_seeds {
            1 => String::new(),
            p => format!(" | phase1 seeds {p}"),
        };
        Ok(format!(
            "quick={} | pretrain {pretrain}{}{phase1} | learner {}{}{}",
            self.size.code(),
            with(&task.pretrain),
            self.learner_budget().join(" "),
            with(&task.learner),
            with(&self.extra)
        ))
    }
}

/// `[mindbridge] …` on stderr, as the scripts log.
fn log(msg: impl std::fmt::Display) {
    eprintln!("[mindbridge] {msg}");
}

/// `date -Is`'s form of now, local time (for commands.log and DONE, as before).
fn now_iso() -> String {
    Command::new("date")
        .arg("-Is")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

/// `1h02m`, `3m05s`, `42s`.
pub fn fmt_dur(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s % 3600 / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

static INTERRUPTED: LazyLock<Arc<AtomicBool>> = LazyLock::new(Arc::default);

/// SIGINT and SIGTERM set [`INTERRUPTED`] (`signal_hook::flag`: the handler only stores to the
/// atomic); the running child is then stopped and nothing half done is marked done.
fn catch_signals() -> anyhow::Result<()> {
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&INTERRUPTED))
            .with_context(|| format!("catching signal {signal}"))?;
    }
    Ok(())
}

fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// Why a supervised process ended early.
#[derive(Debug)]
enum Ended {
    /// Exit status 0.
    Ok,
    /// Another exit status (or none: killed by a signal).
    Failed(Option<i32>),
    /// This process got SIGINT/SIGTERM; the child was stopped.
    Interrupted,
}

/// Runs `command` with stdout and stderr appended to `log`, calling `tick` about every second.
fn supervise(mut command: Command, log: &Path, mut tick: impl FnMut()) -> anyhow::Result<Ended> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    command.stdin(Stdio::null()).stdout(file.try_clone()?).stderr(file);
    let mut child: Child =
        command.spawn().with_context(|| format!("starting {:?}", command.get_program()))?;
    let mut signalled = false;
    let mut last_tick = Instant::now() - Duration::from_secs(1);
    loop {
        if interrupted() && !signalled {
            let _ = rustix::process::kill_process(rustix::process::Pid::from_child(&child), Signal::TERM);
            signalled = true;
        }
        if let Some(status) = child.try_wait()? {
            return Ok(match status.code() {
                _ if interrupted() => Ended::Interrupted,
                Some(0) => Ended::Ok,
                code => Ended::Failed(code),
            });
        }
        if last_tick.elapsed() >= Duration::from_secs(1) {
            tick();
            last_tick = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `exit 1`, or `killed by a signal`.
fn exit_text(code: Option<i32>) -> String {
    code.map_or("killed by a signal".into(), |c| format!("exit {c}"))
}

/// The last lines of a log, for the error message of a failed stage.
fn tail_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Where the binaries and the experiment live.
pub struct Paths {
    /// The folder of the release `learner`, `models`, `gridworld` (beside `mbexperiment`).
    pub bin: PathBuf,
    /// The checkout; the experiment is `experiments/NAME` under it.
    pub root: PathBuf,
}

/// Runs (or continues) the experiment; the summary is the last step.
pub fn run(plan: &Plan, paths: &Paths) -> anyhow::Result<()> {
    plan.validate()?;
    let task = TaskFlags::of(&plan.task)?;
    let rel = PathBuf::from("experiments").join(&plan.name);
    let exp = paths.root.join(&rel);
    let runs_dir = exp.join("runs");
    std::fs::create_dir_all(&runs_dir).with_context(|| format!("creating {}", runs_dir.display()))?;

    let settings = plan.settings()?;
    let settings_path = exp.join("settings");
    if let Ok(old) = std::fs::read_to_string(&settings_path)
        && old.trim_end_matches('\n') != settings
    {
        bail!(
            "{} was started with other settings ({}); now: {settings}. Use a new NAME, or delete {} to mix them anyway",
            exp.display(),
            old.trim_end(),
            settings_path.display()
        );
    }
    std::fs::write(&settings_path, format!("{settings}\n"))?;
    let git = Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(&paths.root)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("?".into(), |o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let line =
        format!("{}  git {git}  scripts/experiment {} {}\n", now_iso(), plan.name, plan.argv.join(" "));
    append(&exp.join("commands.log"), &line)?;
    catch_signals()?;
    let stage = |result: anyhow::Result<()>| {
        if interrupted() {
            log(format!(
                "stopped by a signal; run the same command again to continue: scripts/experiment {} {}",
                plan.name,
                plan.argv.join(" ")
            ));
            std::process::exit(130);
        }
        result
    };
    stage(phase1(plan, paths, &exp, &task))?;
    stage(ceiling(paths, &exp, &rel, &task))?;
    stage(phase2(plan, paths, &exp, &task))?;

    crate::experiment::summarize_and_report(&exp)?;
    log(format!("summary: {}", exp.join("summary.csv").display()));
    log(format!("figure:  {} and {}", exp.join("fig2b.png").display(), exp.join("fig2b.svg").display()));
    Ok(())
}

fn append(path: &Path, text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .with_context(|| format!("appending to {}", path.display()))
}

fn bar(template: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template(template).expect("a valid template"));
    bar
}

/// Phase-1 seed `p`'s models under `exp`: `pretrained` (p = 1, where every experiment before
/// `--phase1-seeds` has its one phase 1) or `pretrained-p<p>`; with `plan`, the bridge without pose
/// tokens beside the same world model (`pretrained-plan`, `pretrained-plan-p<p>`).
pub fn pretrained_dir(exp: &Path, p: u64, plan: bool) -> PathBuf {
    let base = if plan { "pretrained-plan" } else { "pretrained" };
    exp.join(if p <= 1 { base.to_string() } else { format!("{base}-p{p}") })
}

/// Every phase 1 the plan needs, then `phase1.md`, their reports side by side.
fn phase1(plan: &Plan, paths: &Paths, exp: &Path, task: &TaskFlags) -> anyhow::Result<()> {
    let mut reports = String::from("# Phase 1 per seed\n");
    for p in 1..=plan.phase1_seeds {
        let full = pretrained_dir(exp, p, false);
        pretrain(plan, paths, &full, p, task, &[])?;
        let mut dirs = vec![full.clone()];
        if plan.needs_plan_bridge() {
            let variant = pretrained_dir(exp, p, true);
            let world_model = full.join(models::weights::file_name(proto::ModelId::WorldModel));
            let flags = vec![
                "--world-model".to_string(),
                world_model.display().to_string(),
                "--bridge".into(),
                "pose_tokens=false".into(),
            ];
            pretrain(plan, paths, &variant, p, task, &flags)?;
            dirs.push(variant);
        }
        for dir in dirs {
            let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let report = std::fs::read_to_string(dir.join(models::pretrain::REPORT_FILE))?;
            let _ = write!(
                reports,
                "\n## `{name}` (phase-1 seed {p}, `models pretrain --seed {}`)\n\n{report}",
                p - 1
            );
        }
    }
    fsio::write_atomic(&exp.join("phase1.md"), reports.as_bytes())
        .with_context(|| format!("writing {}", exp.join("phase1.md").display()))
}

/// One `models pretrain --seed p−1` into `done` (through `done.partial`), unless it is there.
fn pretrain(
    plan: &Plan,
    paths: &Paths,
    done: &Path,
    p: u64,
    task: &TaskFlags,
    flags: &[String],
) -> anyhow::Result<()> {
    if done.join(models::pretrain::REPORT_FILE).exists() {
        return Ok(());
    }
    let name = done.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let log_path = done.with_file_name(format!("{name}.log"));
    log(format!(
        "phase 1 (seed {p}): pre-training {} into {name} (log: {}) ...",
        if flags.is_empty() { "the world model and the bridge" } else { "the bridge without pose tokens" },
        log_path.display()
    ));
    let partial = done.with_file_name(format!("{name}.partial"));
    for d in [done, &partial] {
        if d.exists() {
            std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
        }
    }
    let mut cmd = Command::new(paths.bin.join("models"));
    cmd.args(["pretrain", "--device", "cpu", "--threads", "2", "--out"]).arg(&partial);
    cmd.args(["--seed", &(p - 1).to_string()]);
    cmd.args(plan.size.pretrain()).args(&task.pretrain).args(flags);
    let spinner = bar("[{prefix}] pre-training: {elapsed}");
    spinner.set_prefix(plan.name.clone());
    let ended = supervise(cmd, &log_path, || spinner.tick())?;
    spinner.finish();
    match ended {
        Ended::Ok => {}
        Ended::Interrupted => bail!("interrupted"),
        Ended::Failed(code) => {
            eprintln!("{}", tail_lines(&log_path, 20));
            bail!("pre-training failed ({}); see {}", exit_text(code), log_path.display());
        }
    }
    std::fs::rename(&partial, done)
        .with_context(|| format!("renaming {} to {}", partial.display(), done.display()))?;
    log(format!("pre-training done: {}", done.join(models::pretrain::REPORT_FILE).display()));
    Ok(())
}

/// The task's exact ceiling over the evaluation episodes the runs are evaluated on (SPEC §2, §7).
fn ceiling(paths: &Paths, exp: &Path, rel: &Path, task: &TaskFlags) -> anyhow::Result<()> {
    let csv = exp.join("ceiling.csv");
    if std::fs::metadata(&csv).is_ok_and(|m| m.len() > 0) {
        return Ok(());
    }
    log(format!("the exact ceiling of {} over the 200 evaluation episodes ...", task.ceiling.join(" ")));
    let txt = exp.join("ceiling.txt");
    let out = std::fs::File::create(&txt).with_context(|| format!("creating {}", txt.display()))?;
    // relative to the checkout, which it runs in, so that ceiling.txt names no absolute path
    let partial = rel.join("ceiling.csv.partial");
    let status = Command::new(paths.bin.join("gridworld"))
        .arg("ceiling")
        .args(&task.ceiling)
        .args(["--episodes", "200", "--json", "--csv"])
        .arg(&partial)
        .current_dir(&paths.root)
        .stdout(out)
        .status()
        .context("starting gridworld ceiling")?;
    ensure!(status.success(), "gridworld ceiling failed; see {}", txt.display());
    std::fs::rename(paths.root.join(&partial), &csv)?;
    let text = std::fs::read_to_string(&txt).unwrap_or_default();
    // The table and its headroom line (what follows is the CSV's path and the JSON line).
    for line in text.lines().take_while(|l| !l.starts_with("wrote ")) {
        eprintln!("{line}");
    }
    Ok(())
}

fn phase2(plan: &Plan, paths: &Paths, exp: &Path, task: &TaskFlags) -> anyhow::Result<()> {
    let runs = plan.runs();
    let total = runs.len() as u64;
    let is_done = |c: Arm, s: u64| exp.join("runs").join(run_name(c, s)).join("DONE").exists();
    let mut done = runs.iter().filter(|&&(c, s)| is_done(c, s)).count() as u64;
    log(format!(
        "phase 2: {total} runs ({} seeds × {} arms, {} actors each, {} phase-1 seed(s)), {done} done already",
        plan.seeds(),
        plan.conditions.len(),
        plan.actors,
        plan.phase1_seeds
    ));
    let progress = bar("[{prefix}] runs {pos}/{len} done | elapsed {elapsed} | {msg}");
    progress.set_prefix(plan.name.clone());
    progress.set_length(total);
    progress.set_position(done);
    let (mut finished_here, mut spent_here) = (0u32, Duration::ZERO);
    for (arm, seed) in runs {
        let name = run_name(arm, seed);
        let dir = exp.join("runs").join(&name);
        if dir.join("DONE").exists() {
            continue;
        }
        std::fs::create_dir_all(&dir)?;
        let log_path = dir.join("learner.log");
        append(&log_path, &format!("=== {}  {name}\n", now_iso()))?;
        // this process's summary, not a previous one's
        let summary_path = dir.join(learner::run::SUMMARY_FILE);
        let _ = std::fs::remove_file(&summary_path);
        let mut cmd = Command::new(paths.bin.join("learner"));
        cmd.arg("--actors").arg(plan.actors.to_string()).arg("--run-dir").arg(&dir);
        let pretrained = pretrained_dir(exp, plan.phase1_of(seed), arm.plan_bridge);
        cmd.args(["--condition", arm.condition.as_str(), "--pretrained"]).arg(pretrained);
        cmd.args([
            "--set",
            &format!("seed={seed}"),
            "--set",
            &format!("run_id=\"{}-{arm}-s{seed}\"", plan.name),
        ]);
        cmd.args(arm.learner_flags());
        cmd.args(plan.learner_budget()).args(&task.learner).args(&plan.extra);
        let t_run = Instant::now();
        let left = total - done;
        let ended = supervise(cmd, &log_path, || {
            let eta = match finished_here {
                0 => "? (after the first run)".to_string(),
                n => fmt_dur((spent_here / n * left as u32).saturating_sub(t_run.elapsed())),
            };
            let steps = last_env_steps(&dir).unwrap_or(0);
            progress.set_message(format!(
                "ETA {eta} | now {name}: {}, env steps {steps}",
                fmt_dur(t_run.elapsed())
            ));
        })?;
        match ended {
            Ended::Ok => {}
            Ended::Interrupted => {
                progress.abandon();
                bail!("interrupted")
            }
            Ended::Failed(code) => {
                progress.abandon();
                eprintln!("{}", tail_lines(&log_path, 20));
                bail!(
                    "run {name} failed ({}); see {}. Rerun the same command to resume it from its checkpoint",
                    exit_text(code),
                    log_path.display()
                );
            }
        }
        // the learner also exits 0 when a signal from elsewhere stopped it: that run is not done
        let summary = read_summary(&summary_path)?;
        if summary.reason == "signal" {
            progress.abandon();
            bail!(
                "run {name} was stopped by a signal before its budget was spent; rerun the same command to continue it"
            );
        }
        std::fs::write(dir.join("DONE"), format!("{}\n", now_iso()))?;
        done += 1;
        finished_here += 1;
        spent_here += t_run.elapsed();
        progress.set_position(done);
    }
    progress.set_message("");
    progress.finish();
    Ok(())
}

fn read_summary(path: &Path) -> anyhow::Result<learner::run::RunSummary> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading {} (the learner writes it when it stops)", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The env steps of the run's latest progress line in `status.jsonl`.
fn last_env_steps(run_dir: &Path) -> Option<u64> {
    node::status::tail(run_dir, 4096).ok()?.into_iter().rev().find_map(|r| match r.event {
        node::status::Event::Progress { env_steps, .. } => Some(env_steps),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Condition;

    fn plan(size: Size, task: &[&str], extra: &[&str]) -> Plan {
        Plan {
            name: "x".into(),
            size,
            seeds: None,
            phase1_seeds: 1,
            conditions: vec![Arm::paper(Condition::Sb), Arm::paper(Condition::NoBelief)],
            actors: 2,
            task: task.iter().map(|s| s.to_string()).collect(),
            extra: extra.iter().map(|s| s.to_string()).collect(),
            argv: vec![],
        }
    }

    #[test]
    fn settings_are_spelled_as_the_shell_script_spelled_them() {
        // what experiments made by the old scripts/experiment hold in their `settings`
        assert_eq!(
            plan(Size::Full, &[], &[]).settings().unwrap(),
            "quick=0 | pretrain (defaults) | learner --set learner.eval_episodes=200"
        );
        assert_eq!(
            plan(Size::Smoke, &[], &[]).settings().unwrap(),
            "quick=2 | pretrain --tuples 1500 --held-out 300 --wm-steps 150 --batch 64 --bridge-steps 20 | learner \
             --set learner.max_env_steps=2500 --set learner.max_seconds=60 --set learner.eval_every=100 --set \
             learner.eval_episodes=200"
        );
        assert_eq!(
            plan(Size::Full, &["pf9-v2", "see_through=false"], &["--set", "learner.samples_per_insert=4"])
                .settings()
                .unwrap(),
            "quick=0 | pretrain (defaults) --task pf9-v2 --task see_through=false | learner --set \
             learner.eval_episodes=200 --set task=pf9-v2 --set task.see_through=false --set \
             learner.samples_per_insert=4"
        );
    }

    #[test]
    fn task_flags_and_their_order() {
        let t = TaskFlags::of(&["pf11-v2".into(), "see_through=false".into()]).unwrap();
        assert_eq!(t.ceiling, ["--task", "pf11-v2", "--set", "see_through=false"]);
        assert_eq!(t.learner, ["--set", "task=pf11-v2", "--set", "task.see_through=false"]);
        assert!(TaskFlags::of(&["see_through=false".into(), "pf9-v2".into()]).is_err());
        assert!(TaskFlags::of(&["Bad".into()]).is_err());
        assert_eq!(TaskFlags::of(&[]).unwrap().ceiling, ["--task", "pf9-v1"]);
    }

    #[test]
    fn runs_are_seed_major_and_the_plan_is_checked() {
        let mut p = plan(Size::Quick, &[], &[]);
        let (sb, none) = (Arm::paper(Condition::Sb), Arm::paper(Condition::NoBelief));
        assert_eq!(p.runs(), [(sb, 1), (none, 1), (sb, 2), (none, 2)]);
        p.validate().unwrap();
        p.phase1_seeds = 0;
        assert!(p.validate().is_err());
        p.phase1_seeds = 1;
        p.conditions.push(Arm::paper(Condition::Sb));
        assert!(p.validate().is_err());
        p.conditions.pop();
        p.name = "a/b".into();
        assert!(p.validate().is_err());
    }

    #[test]
    fn seeds_spread_over_the_phase1_seeds_and_each_has_its_models() {
        let mut p = plan(Size::Full, &[], &[]);
        assert_eq!((1..=4).map(|s| p.phase1_of(s)).collect::<Vec<_>>(), [1, 1, 1, 1]);
        p.phase1_seeds = 3;
        let spread: Vec<u64> = (1..=10).map(|s| p.phase1_of(s)).collect();
        assert_eq!(spread, [1, 2, 3, 1, 2, 3, 1, 2, 3, 1], "10 seeds over 3 phase-1 seeds: 4/3/3");
        assert!(p.settings().unwrap().contains(" | phase1 seeds 3 | "), "{}", p.settings().unwrap());
        let exp = Path::new("e");
        assert_eq!(pretrained_dir(exp, 1, false), Path::new("e/pretrained"), "where one phase 1 always was");
        assert_eq!(pretrained_dir(exp, 2, false), Path::new("e/pretrained-p2"));
        assert_eq!(pretrained_dir(exp, 1, true), Path::new("e/pretrained-plan"));
        assert_eq!(pretrained_dir(exp, 3, true), Path::new("e/pretrained-plan-p3"));
        assert!(!p.needs_plan_bridge());
        p.conditions.push("sb-plan".parse().unwrap());
        assert!(p.needs_plan_bridge());
    }

    #[test]
    fn durations() {
        assert_eq!(fmt_dur(Duration::from_secs(42)), "42s");
        assert_eq!(fmt_dur(Duration::from_secs(185)), "3m05s");
        assert_eq!(fmt_dur(Duration::from_secs(3720)), "1h02m");
    }
}
