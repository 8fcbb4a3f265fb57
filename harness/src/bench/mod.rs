//! The `mbbench` benchmark: what the distributed system costs, printed as markdown tables
//! (docs/PERFORMANCE.md, "Distributed system"). One run measures, on this machine and with the
//! reference in the same run:
//!
//! 1. **Transport overhead.** Two Zenoh sessions in this process over TCP loopback, laid out as a
//!    real run is (the subscriber a listening peer like the embedded learner, the publisher a client
//!    like an actor, `CongestionControl::Block`, a `FifoChannel` of 256 drained by one thread).
//!    RAW publishes random payloads of exactly an experience batch's encoded size (a new buffer per
//!    message, as any producer of new data) and its subscriber takes each payload contiguous. In
//!    WIRE and OURS the publisher encodes each batch with `proto::encode` and moves the buffer into
//!    the put (as the actor does); WIRE's subscriber reads it where it lies and validates it
//!    (`proto::parse_experience`, our layer alone), OURS's calls `Learner::accept` on a learner
//!    whose replay is full and cycling, as after a run's first minutes (`--empty-replay`: starting
//!    empty) (that, the run/actor/sequence checks,
//!    replay insert, metrics: what the learner does with each message).
//!    The ratio WIRE/RAW is the share of the raw transport that our layer leaves (the goal is
//!    ≥ 80 %); OURS/RAW adds the learner's storage. The clock stops when the subscriber has taken
//!    every message the publisher sent (Block loses none), so rates are end to end. RAW, WIRE and
//!    OURS alternate in short rounds so that other load on the machine falls on all alike, and
//!    the process's CPU time per message is
//!    reported beside the rate: on a machine with fewer cores than busy threads the ratio of CPU
//!    per message is the ratio that rates converge to. A second table splits the CPU cost of one
//!    message without transport into encode, the in-place read with validation (and, for
//!    comparison, the owned decode `proto::decode_experience` that the learner used before), validate
//!    alone, and replay insert.
//! 2. **Actor env steps/s with inference.** `ActorCore::step` (B environments, one batched
//!    inference: world-model belief, perspective shift, Q-network) with untrained but loaded weights
//!    (the DQN's marked as trained once, so that the actor acts ε-greedily instead of exploring
//!    uniformly, DECISIONS 61), for the `sb` condition and for `none` (no shift) as the cheap
//!    reference, under both protocols: `frozen` (the default; the actor also copies the beliefs
//!    into the batch it ships) and `joint`. This is the actor's ceiling when
//!    `actor.steps_per_second` does not pace it; the ratio `sb`/`none` at B = 64 is printed.
//!    Each row's window starts with an empty perspective-shift cache (`models::cache`, "cold");
//!    at B = 64 a second, "warm" row follows 50 000 untimed env steps (2 000 with `--quick`),
//!    a running actor's steady state, with the cache's hit rate in the window beside it.
//! 3. **Learner updates/s.** On a full replay (200 000 tuples: an actor's batches until
//!    `min_replay`, then the same batches again; what a sample costs depends on how far apart its
//!    rows lie, not on their content). Under the joint protocol each of the three updates alone
//!    on `replay.sample(64)` (the DQN's includes the belief features of s and s′ under the
//!    current models, which is where its time goes with `sb`), then `Learner::iterate` at the
//!    default ratios (world model 1, bridge 1/2, DQN 1 per iteration, weights exported every
//!    `broadcast_every` iterations). Under the frozen protocol, the replay filled by an `sb`
//!    actor that ships its beliefs: the DQN update as `iterate` runs it (`dqn`: 64 indices drawn,
//!    the stored beliefs read from the ring, with the pose features only under the
//!    `dqn.pose_features` ablation, the update); the same
//!    `Dqn::train_step` on ready random tensors of the same shape, in the same floating-point
//!    mode (`learner::trainer::FlushSubnormals`) (`dqn_mlp`: the bare MLP update, the floor the
//!    `dqn` row is measured against; the two alternate in rounds so that other load falls on
//!    both alike); and `iterate` (DQN updates only). The rate limiter is opened so that only
//!    compute bounds the rates; the world model and bridge are untrained (their cost does not
//!    depend on their values). Beside wall time, the CPU time of this thread per update
//!    (libtorch runs on it), which other load on the machine disturbs less.
//! 4. **Memory per process.** Peak RSS of the real `actor` binary, once with `--joint` and no
//!    learner (random actions; under the frozen protocol it would wait for weights without
//!    stepping) and once under the frozen protocol with weights served by a stand-in
//!    latest-weights queryable so that it runs its `sb` inference, split into private memory
//!    (what each more actor costs) and mapped files (libtorch, shared by every process on the
//!    host); and this process's RSS at the end of part 3 as a stand-in for the learner (the
//!    frozen protocol's models, optimisers and a full default-capacity replay with beliefs).
//!
//! 5. **The main job against its peer** (`--only peer`, [`peer`]): Stable-Baselines3's
//!    DQN at our network, batch, γ and replay ratio, then our phase 2 (the real `learner` with 2
//!    local actors) for the same env steps, per belief; env steps/s and updates/s, the ratio, and
//!    where our learner's wall time went. Like every part it runs unless `--only` picks others.
//!
//! The flags are the `mbbench` binary's; parts 4 and 5 need the `actor`, `learner` and `models`
//! binaries beside it (`cargo build --release --bins`).
//!
//! The tables go to stdout, progress to stderr. `--json PATH` also writes one JSON object per
//! measurement per line to PATH (`--json -`: the JSON lines to stdout and the tables to stderr,
//! so that each stream holds one format). Every object has `"part"`: `machine` (once, first:
//! date, cores, CPU, load average, settings, task, git revision), `transport` and `codec` (part 1),
//! `actor`, `learner`, `memory`, `peer` and `system` (part 5), `ratio` (the goals: issue 9 item
//! 8's `actor_sb_over_none` and `dqn_over_dqn_mlp`, issue 20's `system_over_sb3_env_steps` per
//! belief, with the value and the goal) and `end` (the load average at the end).
//! Units are in the key names (`_per_s`, `_ms`, `_us`, `_mib`); rates are floats as measured.
//!
//! One module per part ([`transport`], [`inference`], [`updates`], [`memory`], [`peer`]), the report
//! sink in [`report`], what is measured of processes and the machine in [`process`]; the
//! `mbbench` binary parses the flags and calls the parts in order.

use std::net::TcpListener;
use std::process::Command;

use actor::ActorCore;
use anyhow::{Context, anyhow, bail};
use config::{Protocol, RunConfig};
use gridworld::task::PersonFollowingConfig;
use learner::trainer::Trainers;
use proto::{ExperienceBatch, ModelId, WeightsMessage};
use serde_json::json;
use tch::Device;

pub mod inference;
pub mod memory;
pub mod peer;
pub mod process;
pub mod report;
pub mod transport;
pub mod updates;

use report::{Report, say};

/// The actor id every benchmark batch carries.
pub(crate) const ACTOR_ID: u32 = 0;
pub(crate) const MIB: f64 = 1024.0 * 1024.0;

/// What every part of one run shares.
#[derive(Clone, Debug)]
pub struct Bench {
    /// The task preset of `--task` (SPEC §2), by name and as its config.
    pub task_name: String,
    pub task: PersonFollowingConfig,
    /// Seconds per measurement.
    pub secs: f64,
    /// `--quick`: a smoke run; some parts also shorten their warm-ups and runs.
    pub quick: bool,
}

impl Bench {
    /// `--seconds` (0.2 with `--quick`) on the preset `task`.
    pub fn new(task: &str, seconds: f64, quick: bool) -> anyhow::Result<Bench> {
        let secs = if quick { 0.2 } else { seconds };
        if secs.is_nan() || secs <= 0.0 {
            bail!("--seconds must be positive, got {secs}");
        }
        let preset = PersonFollowingConfig::preset(task).map_err(|e| anyhow!("--task: {e}"))?;
        Ok(Bench { task_name: task.to_string(), task: preset, secs, quick })
    }

    /// The run config every part starts from: the defaults (5 × 5 views, 8-step plans, belief
    /// `sb`) on this run's task, under `protocol`.
    pub fn config(&self, protocol: Protocol) -> RunConfig {
        RunConfig { protocol, task: self.task, ..RunConfig::default() }
    }
}

/// The `machine` row and the tables' heading: date, cores, CPU, load average, settings, task and
/// git revision.
pub fn machine_facts(rep: &mut Report, b: &Bench) -> anyhow::Result<()> {
    let (secs, quick, task) = (b.secs, b.quick, b.task_name.as_str());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = process::cpu_model().unwrap_or_else(|| "unknown CPU".into());
    let date = Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown date".into());
    let load = process::load_average();
    let git = node::GIT_REVISION.to_string();
    say!(rep, "# mbbench\n");
    say!(
        rep,
        "{date}; nproc {cores}; {cpu}; load average {} at the start; {secs} s per measurement{}; \
        libtorch 1 thread, CPU; task {task}; git {git}\n",
        load.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(" "),
        if quick { " (--quick)" } else { "" }
    );
    rep.record(json!({
        "part": "machine", "date": date, "nproc": cores, "cpu": cpu, "load_avg": load,
        "seconds": secs, "quick": quick, "torch_threads": 1, "device": "cpu", "git": git, "task": task,
    }))
}

/// The last table line and the `end` row: the load average at the end.
pub fn end(rep: &mut Report) -> anyhow::Result<()> {
    let load = process::load_average();
    say!(
        rep,
        "Load average {} at the end.",
        load.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(" ")
    );
    rep.record(json!({"part": "end", "load_avg": load}))
}

/// The weights messages of `trainers`' three models at version 1, the DQN's marked as trained
/// once (`step` 1), so that an actor acts ε-greedily on them instead of exploring uniformly
/// (DECISIONS 61) and runs its whole inference.
pub(crate) fn stand_in_weights(trainers: &Trainers) -> anyhow::Result<Vec<WeightsMessage>> {
    let mut out = Vec::with_capacity(ModelId::ALL.len());
    for model in ModelId::ALL {
        let mut msg = trainers.message(model, 1)?;
        if model == ModelId::Dqn {
            msg.step = msg.step.max(1);
        }
        out.push(msg);
    }
    Ok(out)
}

/// An actor of `cfg` with `weights` loaded, ready to run its inference.
pub(crate) fn loaded_actor(cfg: &RunConfig, weights: &[WeightsMessage]) -> anyhow::Result<ActorCore> {
    let mut core = ActorCore::new(cfg, ACTOR_ID, 1, Device::Cpu)?;
    for msg in weights {
        core.models.apply(msg).with_context(|| format!("loading {} weights into the actor", msg.model))?;
    }
    if !core.models.ready(cfg.condition) || core.models.dqn_updates == 0 {
        bail!("the actor's models are not ready after loading all three weights messages");
    }
    Ok(core)
}

/// `n` real experience batches of E × T from an actor acting randomly (no weights loaded).
pub(crate) fn real_batches(
    cfg: &RunConfig,
    e: usize,
    t: usize,
    n: usize,
) -> anyhow::Result<Vec<ExperienceBatch>> {
    let mut cfg = cfg.clone();
    cfg.actor.num_envs = e;
    cfg.actor.send_every = t;
    let mut core = ActorCore::new(&cfg, ACTOR_ID, 1, Device::Cpu).context("building an actor for batches")?;
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        if let Some(b) = core.step()?.batch {
            out.push(b);
        }
    }
    Ok(out)
}

/// The smallest and the largest of `xs`.
pub(crate) fn range(xs: &[f64]) -> (f64, f64) {
    xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| (lo.min(x), hi.max(x)))
}

/// A port nothing listens on right now (bound once by the OS, then released).
pub(crate) fn free_port() -> anyhow::Result<u16> {
    let l = TcpListener::bind("127.0.0.1:0").context("binding 127.0.0.1:0 to find a free port")?;
    Ok(l.local_addr()?.port())
}
