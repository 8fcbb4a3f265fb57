//! `mbbench`: what the distributed system costs, printed as markdown tables (docs/PERFORMANCE.md,
//! "Distributed system"). One run measures, on this machine and with the reference in the same run:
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
//! 5. **The main job against its peer** (`--only peer`, [`harness::peer`]): Stable-Baselines3's
//!    DQN at our network, batch, γ and replay ratio, then our phase 2 (the real `learner` with 2
//!    local actors) for the same env steps, per belief; env steps/s and updates/s, the ratio, and
//!    where our learner's wall time went. Like every part it runs unless `--only` picks others.
//!
//! Usage: `mbbench [--seconds S] [--quick] [--only PART]... [--json PATH] [--insecure-transport]
//! [--empty-replay] [--task NAME] [--peer-steps N] [--peer-pretrained DIR] [--peer-beliefs LIST]`;
//! the `actor`, `learner` and `models` binaries must sit next to this one (`cargo build --release
//! --bins`).
//!
//! The tables go to stdout, progress to stderr. `--json PATH` also writes one JSON object per
//! measurement per line to PATH (`--json -`: the JSON lines to stdout and the tables to stderr,
//! so that each stream holds one format). Every object has `"part"`: `machine` (once, first:
//! date, cores, CPU, load average, settings, task, git revision), `transport` and `codec` (part 1),
//! `actor`, `learner`, `memory`, `peer` and `system` (part 5), `ratio` (the goals: issue 9 item
//! 8's `actor_sb_over_none` and `dqn_over_dqn_mlp`, issue 20's `system_over_sb3_env_steps` per
//! belief, with the value and the goal) and `end` (the load average at the end).
//! Units are in the key names (`_per_s`, `_ms`, `_us`, `_mib`); rates are floats as measured.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use actor::ActorCore;
use anyhow::{Context, anyhow, bail};
use clap::Parser;
use config::{Protocol, RunConfig};
use learner::core::Learner;
use learner::replay::Replay;
use learner::trainer::{FlushSubnormals, Trainers};
use models::belief::Condition;
use models::dqn::{Dqn, DqnBatch};
use node::net::Join;
use node::security::{Credentials, Security};
use proto::{ExperienceBatch, Keys, ModelId, WeightsMessage};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use tch::{Device, Kind, Tensor};
use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

#[derive(Parser, Debug)]
#[command(about = "mindbridge distributed-system benchmark: transport, actor, learner and memory tables")]
struct Args {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Smoke run: 0.2 s per measurement; checks that every part works, the numbers mean little.
    #[arg(long)]
    quick: bool,
    /// Run only these parts (transport, actor, learner, memory, peer; repeatable; default all).
    #[arg(long, value_parser = ["transport", "actor", "learner", "memory", "peer"])]
    only: Vec<String>,
    /// Peer: env steps of each run (SB3's DQN and our phase 2 per belief).
    #[arg(long, default_value_t = 40_000)]
    peer_steps: u64,
    /// The task preset every part runs on (SPEC §2: pf9-v1, pf9-v2, pf11-v2, pf13-v2).
    #[arg(long, default_value = "pf9-v1")]
    task: String,
    /// Peer: a `models pretrain` output for our phase-2 runs (default: untrained stand-ins, made here).
    #[arg(long, value_name = "DIR")]
    peer_pretrained: Option<PathBuf>,
    /// Peer: our belief conditions, in order.
    #[arg(long, value_delimiter = ',', default_value = "none,sb")]
    peer_beliefs: Vec<String>,
    /// Also write one JSON object per measurement per line to PATH (`-`: the JSON lines to
    /// stdout and the tables to stderr).
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
    /// Transport without logins and access control (`--insecure`'s sessions): what security costs,
    /// against a run without this flag.
    #[arg(long)]
    insecure_transport: bool,
    /// Transport: OURS on a learner whose replay starts empty (as this table measured before
    /// 2026-12-16: the inserts then also pay the first touch of the ring's pages), instead of
    /// a full, cycling one.
    #[arg(long)]
    empty_replay: bool,
}

/// Experience batch shapes (protocol, E streams × T steps) of the transport table; views and plans
/// are the task's defaults (5 × 5, 8 steps). The joint protocol's three shapes (no beliefs
/// shipped: what this table measured from the start), then the default run's batches (frozen
/// protocol, 16 × 16, every observation carrying its beliefs).
const SHAPES: [(Protocol, usize, usize); 4] = [
    (Protocol::Joint, 16, 16),
    (Protocol::Joint, 64, 16),
    (Protocol::Joint, 16, 64),
    (Protocol::Frozen, 16, 16),
];
/// Messages per timed transfer at most (the clock usually stops first).
const MAX_MESSAGES: u64 = 200_000;
/// Alternating RAW / OURS rounds per batch shape.
const ROUNDS: usize = 4;
/// Alternating rounds of the frozen DQN update and the bare MLP update.
const LEARNER_ROUNDS: usize = 8;
/// Untimed messages before each timed transfer.
const WARMUP_MESSAGES: u64 = 64;
/// Distinct real batches per shape the publisher cycles through.
const DISTINCT_BATCHES: usize = 8;
/// The actor id every benchmark batch carries.
const ACTOR_ID: u32 = 0;
const MB: f64 = 1e6;
const MIB: f64 = 1024.0 * 1024.0;

/// One line of the tables (`say!(rep)`: an empty one).
macro_rules! say {
    ($rep:expr) => { $rep.line(format_args!("")) };
    ($rep:expr, $($arg:tt)*) => { $rep.line(format_args!($($arg)*)) };
}

fn main() -> anyhow::Result<()> {
    models::device::keep_freed_memory();
    let args = Args::parse();
    let secs = if args.quick { 0.2 } else { args.seconds };
    if secs.is_nan() || secs <= 0.0 {
        bail!("--seconds must be positive, got {secs}");
    }
    tch::set_num_threads(1);
    let task =
        gridworld::task::PersonFollowingConfig::preset(&args.task).map_err(|e| anyhow!("--task: {e}"))?;
    TASK.set(task).expect("set once");
    let mut rep = Report::open(args.json.as_deref())?;
    machine_facts(&mut rep, secs, args.quick, &args.task)?;
    let part = |name: &str| args.only.is_empty() || args.only.iter().any(|p| p == name);
    if part("transport") {
        transport(&mut rep, secs, args.insecure_transport, args.empty_replay)?;
    }
    if part("actor") {
        actor_inference(&mut rep, secs, if args.quick { 2_000 } else { WARM_ENV_STEPS })?;
    }
    // the learner-like RSS row of part 4 is this process after part 3
    let learner_rss = if part("learner") { Some(learner_updates(&mut rep, secs)?) } else { None };
    if part("memory") {
        memory(&mut rep, learner_rss, args.quick)?;
    }
    if part("peer") {
        peer(&mut rep, &args)?;
    }
    let load = load_average();
    say!(
        rep,
        "Load average {} at the end.",
        load.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(" ")
    );
    rep.record(json!({"part": "end", "load_avg": load}))?;
    rep.finish()
}

/// Part 5: our main job's phase 2 against Stable-Baselines3's DQN at the same replay ratio
/// ([`harness::peer`]), one after the other in this run; `--quick` runs 4 000 env steps each.
fn peer(rep: &mut Report, args: &Args) -> anyhow::Result<()> {
    let steps = if args.quick { 4_000 } else { args.peer_steps };
    let cfg = config(Protocol::Frozen);
    let bin_dir = std::env::current_exe().context("locating the mbbench executable")?;
    let bin_dir = bin_dir.parent().context("the mbbench executable's folder")?;
    let scratch = tempfile::tempdir().context("making a scratch folder for the phase-2 runs")?;
    let pretrained =
        harness::peer::pretrained(bin_dir, args.peer_pretrained.as_deref(), &args.task, scratch.path())?;
    let freq = harness::peer::train_freq(&cfg)?;
    eprintln!("peer: Stable-Baselines3 DQN, {steps} env steps ...");
    let mut rows = vec![harness::peer::sb3(&cfg, steps, 1)?];
    let phase2 = harness::peer::Phase2 {
        bin_dir,
        pretrained: &pretrained,
        task: &args.task,
        actors: 2,
        steps,
        scratch: scratch.path(),
    };
    for belief in &args.peer_beliefs {
        eprintln!("peer: our phase 2 ({belief}, 2 local actors), {steps} env steps ...");
        rows.push(harness::peer::mindbridge(&phase2, belief, free_port()?)?);
    }
    let models = if args.peer_pretrained.is_some() {
        "the given pre-trained models"
    } else {
        "untrained stand-in models"
    };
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
        args.task,
        cfg.learner.eval_every,
    );
    say!(
        rep,
        "| system | belief | env steps | DQN updates | seconds | env steps/s | updates/s | × SB3 env steps/s | loop updates/s |"
    );
    say!(rep, "|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let base = rows[0].env_steps_per_s();
    for r in &rows {
        let belief = r.belief.clone().unwrap_or_else(|| "—".into());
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
        if let Some(b) = &r.belief {
            v["belief"] = json!(b);
            v["loop_seconds"] = json!(r.loop_seconds);
            v["stages_s"] = json!(r.stages.iter().cloned().collect::<std::collections::BTreeMap<_, _>>());
        }
        rep.record(v)?;
    }
    say!(rep);
    for r in &rows[1..] {
        let ratio = r.env_steps_per_s() / base;
        say!(rep, "`{}`: {:.2}× SB3's env steps/s (goal ≥ 5×).", r.belief.as_deref().unwrap_or("?"), ratio);
        rep.record(json!({"part": "ratio", "name": "system_over_sb3_env_steps", "belief": r.belief, "value": ratio, "goal": 5.0}))?;
    }
    say!(rep, "\nWhere our learner's wall time went (seconds, `summary.json`'s stages):\n");
    let names: Vec<String> =
        rows.get(1).map(|r| r.stages.iter().map(|(k, _)| k.clone()).collect()).unwrap_or_default();
    say!(rep, "| belief | {} |", names.join(" | "));
    say!(rep, "|---|{}", "---:|".repeat(names.len()));
    for r in &rows[1..] {
        let cells: Vec<String> = r.stages.iter().map(|(_, v)| format!("{v:.2}")).collect();
        say!(rep, "| {} | {} |", r.belief.as_deref().unwrap_or("?"), cells.join(" | "));
    }
    say!(rep);
    Ok(())
}

/// Where the results go: the markdown tables, and with `--json` one JSON object per measurement
/// per line (see the module doc).
struct Report {
    tables: Box<dyn Write>,
    /// The JSON lines' sink and its name for error messages.
    json: Option<(Box<dyn Write>, String)>,
}

impl Report {
    fn open(json: Option<&Path>) -> anyhow::Result<Report> {
        let stdout = || Box::new(std::io::stdout()) as Box<dyn Write>;
        Ok(match json {
            None => Report { tables: stdout(), json: None },
            Some(p) if p == Path::new("-") => {
                Report { tables: Box::new(std::io::stderr()), json: Some((stdout(), "stdout".into())) }
            }
            Some(p) => {
                let f =
                    File::create(p).with_context(|| format!("creating the --json file {}", p.display()))?;
                Report {
                    tables: stdout(),
                    json: Some((Box::new(BufWriter::new(f)), p.display().to_string())),
                }
            }
        })
    }

    /// Writes one line of the tables; panics if the output is gone, as `println!` does.
    fn line(&mut self, text: std::fmt::Arguments) {
        writeln!(self.tables, "{text}").expect("writing the tables");
    }

    /// Writes one JSON line (with `--json`; otherwise nothing).
    fn record(&mut self, v: serde_json::Value) -> anyhow::Result<()> {
        if let Some((w, name)) = &mut self.json {
            writeln!(w, "{v}").with_context(|| format!("writing a JSON line to {name}"))?;
        }
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<()> {
        self.tables.flush().context("flushing the tables")?;
        if let Some((w, name)) = &mut self.json {
            w.flush().with_context(|| format!("flushing the JSON lines to {name}"))?;
        }
        Ok(())
    }
}

/// The 1-, 5- and 15-minute load averages (empty if /proc/loadavg is unreadable).
fn load_average() -> Vec<f64> {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    text.split_whitespace().take(3).filter_map(|x| x.parse().ok()).collect()
}

fn machine_facts(rep: &mut Report, secs: f64, quick: bool, task: &str) -> anyhow::Result<()> {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let date = Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown date".into());
    let load = load_average();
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

/// The run config every part starts from: the defaults (PersonFollowing-9x9, 5 × 5 views, 8-step
/// plans, belief `sb`) under `protocol`.
fn config(protocol: Protocol) -> RunConfig {
    let task = TASK.get().cloned().unwrap_or_default();
    RunConfig { protocol, task, ..RunConfig::default() }
}

/// The task of `--task`, set once at the start.
static TASK: std::sync::OnceLock<gridworld::task::PersonFollowingConfig> = std::sync::OnceLock::new();

/// The weights messages of `trainers`' three models at version 1, the DQN's marked as trained
/// once (`step` 1), so that an actor acts ε-greedily on them instead of exploring uniformly
/// (DECISIONS 61) and runs its whole inference.
fn stand_in_weights(trainers: &Trainers) -> anyhow::Result<Vec<WeightsMessage>> {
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
fn loaded_actor(cfg: &RunConfig, weights: &[WeightsMessage]) -> anyhow::Result<ActorCore> {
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
fn real_batches(cfg: &RunConfig, e: usize, t: usize, n: usize) -> anyhow::Result<Vec<ExperienceBatch>> {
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

// ---------------------------------------------------------------------------------------------
// 1. transport

/// A publisher session and a subscriber session connected over TCP loopback.
struct Link {
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    sessions: [Session; 2],
}

impl Link {
    fn open(keys: &Keys, insecure: bool) -> anyhow::Result<Link> {
        let port = free_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        // secured as the embedded default is (SPEC §6): logins checked, the access-control list
        // enforced on every message, so the figures include what security costs
        let secrets = std::env::temp_dir().join(format!("mbbench-secrets-{}-{port}", std::process::id()));
        let creds = Credentials::generate(keys.run(), ACTOR_ID + 1);
        let dictionary = creds.write_dictionary(&secrets)?;
        let guard = match insecure {
            true => Security::Insecure,
            false => Security::Guard { dictionary, acl: node::security::acl(keys, ACTOR_ID + 1) },
        };
        let sub_session = node::net::open(&Join::Listen(vec![endpoint.clone()]), &guard)?;
        let _ = std::fs::remove_dir_all(&secrets);
        let subscriber = sub_session
            .declare_subscriber(keys.experience_all())
            .with(FifoChannel::new(256))
            .wait()
            .map_err(|e| anyhow!("declaring the benchmark subscriber: {e}"))?;
        let login = match insecure {
            true => Security::Insecure,
            false => Security::Login(creds.actor(ACTOR_ID)?.clone()),
        };
        let pub_session = node::net::open(&Join::Connect(vec![endpoint]), &login)?;
        let publisher = pub_session
            .declare_publisher(keys.experience(ACTOR_ID))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("declaring the benchmark publisher: {e}"))?;
        // puts before the subscription reached the publisher would go to nobody
        let t0 = Instant::now();
        while !publisher.matching_status().wait().map_err(|e| anyhow!("matching status: {e}"))?.matching() {
            if t0.elapsed() > Duration::from_secs(10) {
                bail!("the loopback publisher saw no subscriber within 10 s (port {port})");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(Link { publisher, subscriber, sessions: [sub_session, pub_session] })
    }

    fn close(self) {
        drop(self.publisher);
        drop(self.subscriber);
        for s in self.sessions {
            let _ = s.close().wait();
        }
    }
}

/// User and system CPU time of this process so far, in seconds.
fn cpu_time() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(u.ru_utime) + secs(u.ru_stime)
}

/// The smallest and the largest of `xs`.
fn range(xs: &[f64]) -> (f64, f64) {
    xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| (lo.min(x), hi.max(x)))
}

/// A port nothing listens on right now (bound once by the OS, then released).
fn free_port() -> anyhow::Result<u16> {
    let l = TcpListener::bind("127.0.0.1:0").context("binding 127.0.0.1:0 to find a free port")?;
    Ok(l.local_addr()?.port())
}

/// One path's transfers over the alternating rounds, and its rate relative to RAW per round.
#[derive(Clone, Debug, Default)]
struct PathRun {
    total: Transfer,
    ratios: Vec<f64>,
}

/// What one transfer moved.
#[derive(Clone, Copy, Debug, Default)]
struct Transfer {
    messages: u64,
    bytes: u64,
    seconds: f64,
    /// CPU time of the whole process (both sessions, both ends) meanwhile.
    cpu_seconds: f64,
}

impl Transfer {
    fn rate(&self) -> f64 {
        self.messages as f64 / self.seconds
    }

    fn add(&mut self, o: Transfer) {
        self.messages += o.messages;
        self.bytes += o.bytes;
        self.seconds += o.seconds;
        self.cpu_seconds += o.cpu_seconds;
    }

    /// Process CPU time per message, in seconds.
    fn cpu_per_message(&self) -> f64 {
        self.cpu_seconds / self.messages as f64
    }
}

/// Publishes `make(i)` on a second thread until `max` messages or `secs` seconds, while this thread
/// takes every message off the subscriber queue and hands it to `consume`; the clock stops when
/// the last message sent has been consumed.
fn pump<F, C>(link: &Link, max: u64, secs: f64, make: F, mut consume: C) -> anyhow::Result<Transfer>
where
    F: FnMut(u64) -> ZBytes + Send,
    C: FnMut(&Sample) -> anyhow::Result<()>,
{
    let (sent, done, stop) = (AtomicU64::new(0), AtomicBool::new(false), AtomicBool::new(false));
    let (t0, cpu0) = (Instant::now(), cpu_time());
    std::thread::scope(|scope| {
        let (publisher, sent, done, stop) = (&link.publisher, &sent, &done, &stop);
        let publishing = scope.spawn(move || -> anyhow::Result<()> {
            let mut make = make;
            let deadline = t0 + Duration::from_secs_f64(secs);
            let mut n = 0;
            let result = loop {
                if n >= max || stop.load(Ordering::Relaxed) || Instant::now() >= deadline {
                    break Ok(());
                }
                if let Err(e) = publisher.put(make(n)).wait() {
                    break Err(anyhow!("publishing message {n}: {e}"));
                }
                n += 1;
            };
            sent.store(n, Ordering::SeqCst);
            done.store(true, Ordering::SeqCst);
            result
        });
        let (mut got, mut bytes, mut failed, mut done_at) = (0u64, 0u64, None, None::<Instant>);
        loop {
            if done.load(Ordering::SeqCst) {
                if got == sent.load(Ordering::SeqCst) {
                    break;
                }
                let at = *done_at.get_or_insert_with(Instant::now);
                if at.elapsed() > Duration::from_secs(10) {
                    failed.get_or_insert(anyhow!(
                        "{} of {} messages never arrived within 10 s of the last put",
                        sent.load(Ordering::SeqCst) - got,
                        sent.load(Ordering::SeqCst)
                    ));
                    break;
                }
            }
            match link.subscriber.recv_timeout(Duration::from_millis(20)) {
                Ok(Some(sample)) => {
                    got += 1;
                    bytes += sample.payload().len() as u64;
                    if failed.is_none()
                        && let Err(e) = consume(&sample)
                    {
                        // keep draining so that a blocked publisher can finish
                        stop.store(true, Ordering::Relaxed);
                        failed = Some(e);
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    failed.get_or_insert(anyhow!("the subscriber queue closed: {e}"));
                    break;
                }
            }
        }
        let (seconds, cpu_seconds) = (t0.elapsed().as_secs_f64(), cpu_time() - cpu0);
        publishing.join().map_err(|_| anyhow!("the publisher thread panicked"))??;
        match failed {
            Some(e) => Err(e),
            None => Ok(Transfer { messages: got, bytes, seconds, cpu_seconds }),
        }
    })
}

/// `batches` as the frozen protocol ships them: every observation with beliefs of width `dim`
/// (random probabilities: on the wire and in the replay they cost what an actor's do).
fn with_beliefs(batches: Vec<ExperienceBatch>, dim: usize, rng: &mut ChaCha8Rng) -> Vec<ExperienceBatch> {
    let mut batches = batches;
    for b in &mut batches {
        b.obs.belief_dim = dim as u16;
        b.obs.belief = (0..b.obs.len() * dim).map(|_| rng.random::<f32>()).collect();
        b.obs.flags.iter_mut().for_each(|f| *f |= proto::flags::BELIEFS);
    }
    batches
}

fn transport(rep: &mut Report, secs: f64, insecure: bool, empty_replay: bool) -> anyhow::Result<()> {
    let joint = config(Protocol::Joint);
    let keys = Keys::new(&joint.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    let how = if insecure { "without logins or access control (--insecure-transport)" } else { "secured" };
    eprintln!("[mbbench] 1. transport: opening two Zenoh sessions over TCP loopback, {how}");
    let link = Link::open(&keys, insecure)?;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut rows = Vec::new();
    let mut costs = Vec::new();
    for (protocol, e, t) in SHAPES {
        let cfg = config(protocol);
        let mut learner = Learner::new(&cfg, Device::Cpu)?;
        let mut seq = 0u64; // one increasing sequence across this learner's transfers: it counts gaps
        eprintln!("[mbbench] 1. transport: {} {e}×{t}", protocol.as_str());
        // batches of real steps (the joint actor needs no weights), with beliefs where shipped
        let mut batches = real_batches(&joint, e, t, DISTINCT_BATCHES)?;
        if cfg.belief_dim() > 0 {
            batches = with_beliefs(batches, cfg.belief_dim(), &mut rng);
        }
        // the learner's replay full and cycling, as after the first minutes of a run (OURS would
        // otherwise also pay the kernel's first touch of the ring's pages)
        if !empty_replay {
            fill(&mut learner.replay, &batches[0]);
        }
        let len = proto::encoded_len(&batches[0]);
        let mut raw = vec![0u8; len];
        rng.fill_bytes(&mut raw);
        // a producer of new data hands Zenoh a new buffer per message (one copy, as the actor's encode)
        let raw_make = |_: u64| ZBytes::from(raw.clone());
        // a subscriber that uses the data needs it contiguous (as `accept` does)
        let raw_take = |s: &Sample| {
            std::hint::black_box(s.payload().to_bytes().len());
            anyhow::Ok(())
        };
        let before = learner.counters.clone();
        // the publisher side of both OURS paths: as the actor, the encoded buffer moves into the put
        let encoder = |batches: Vec<ExperienceBatch>, base: u64| {
            let mut batches = batches;
            move |i: u64| {
                let b = &mut batches[i as usize % DISTINCT_BATCHES];
                b.seq = base + i;
                ZBytes::from(proto::encode(b))
            }
        };
        // WIRE: our layer alone — read the batch where it lies and validate it (what every
        // received message costs before the learner stores it, `proto::parse_experience`)
        let wire = |batches: Vec<ExperienceBatch>, max: u64, secs: f64, seq: u64| {
            let limits = proto::Limits::default();
            let take = |s: &Sample| {
                let bytes = s.payload().to_bytes();
                let b = proto::parse_experience(&bytes, &limits).map_err(|e| anyhow!("rejected: {e}"))?;
                std::hint::black_box(&b);
                anyhow::Ok(())
            };
            // the learner never sees these, so they take no sequence numbers from it
            pump(&link, max, secs, encoder(batches, seq), take)
        };
        // OURS: what the learner does with each message — `Learner::accept` (decode, validate,
        // run/actor/sequence checks, replay insert, metrics)
        let mut ours = |batches: Vec<ExperienceBatch>, max: u64, secs: f64, seq: &mut u64| {
            let accept = |s: &Sample| {
                let key_actor = proto::actor_from_key(s.key_expr().as_str());
                learner
                    .accept(&s.payload().to_bytes(), key_actor)
                    .map(|_| ())
                    .map_err(|why| anyhow!("rejected: {why}"))
            };
            let x = pump(&link, max, secs, encoder(batches, *seq), accept)?;
            *seq += x.messages;
            anyhow::Ok(x)
        };
        pump(&link, WARMUP_MESSAGES, 10.0, raw_make, raw_take)?;
        wire(batches.clone(), WARMUP_MESSAGES, 10.0, seq)?;
        ours(batches.clone(), WARMUP_MESSAGES, 10.0, &mut seq)?;
        // RAW, WIRE and OURS alternate in short rounds, so that load from other work on the
        // machine falls on all alike
        let mut paths = [PathRun::default(), PathRun::default(), PathRun::default()];
        let round = (MAX_MESSAGES / ROUNDS as u64, secs / ROUNDS as f64);
        for _ in 0..ROUNDS {
            let x = pump(&link, round.0, round.1, raw_make, raw_take)?;
            let w = wire(batches.clone(), round.0, round.1, seq)?;
            let y = ours(batches.clone(), round.0, round.1, &mut seq)?;
            for (p, z) in paths.iter_mut().zip([x, w, y]) {
                p.ratios.push(z.rate() / x.rate());
                p.total.add(z);
            }
        }
        let accepted = learner.counters.batches - before.batches;
        let want = paths[2].total.messages + WARMUP_MESSAGES;
        if learner.counters.batches_lost != before.batches_lost || accepted != want {
            bail!("the learner accepted {accepted} of {want} batches");
        }
        rows.push((protocol, e, t, len, paths));
        costs.push((protocol, e, t, len, codec_cost(&mut learner, batches, secs / 2.0, &mut seq)?));
    }
    link.close();

    let replay = if empty_replay { "replay starting empty" } else { "full replay" };
    say!(
        rep,
        "## 1. Transport: actor → learner experience vs raw Zenoh (TCP loopback, one process, {replay})\n"
    );
    say!(
        rep,
        "| protocol | batch E×T | bytes/message | path | messages | messages/s | env steps/s | MB/s | of RAW \
        (range over {ROUNDS} rounds) | CPU per message (µs, whole process) | of RAW by CPU |"
    );
    say!(rep, "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|");
    for (protocol, e, t, len, paths) in &rows {
        let raw = &paths[0].total;
        for (name, p) in ["RAW", "WIRE", "OURS"].into_iter().zip(paths) {
            let x = &p.total;
            let (lo, hi) = range(&p.ratios);
            let (of_raw, by_cpu) = (x.rate() / raw.rate(), raw.cpu_per_message() / x.cpu_per_message());
            let (ratio, by_cpu_cell) = if name == "RAW" {
                ("—".into(), "—".into())
            } else {
                (
                    format!("{:.0} % ({:.0}–{:.0} %)", 100.0 * of_raw, 100.0 * lo, 100.0 * hi),
                    format!("{:.0} %", 100.0 * by_cpu),
                )
            };
            say!(
                rep,
                "| {} | {e}×{t} | {len} | {name} | {} | {:.0} | {:.0} | {:.1} | {ratio} | {:.1} | {by_cpu_cell} |",
                protocol.as_str(),
                x.messages,
                x.rate(),
                x.rate() * (e * t) as f64,
                x.bytes as f64 / x.seconds / MB,
                x.cpu_per_message() * 1e6,
            );
            rep.record(json!({
                "part": "transport", "protocol": protocol.as_str(), "batch": format!("{e}x{t}"),
                "bytes_per_message": len, "path": name, "messages": x.messages,
                "messages_per_s": x.rate(), "env_steps_per_s": x.rate() * (e * t) as f64,
                "mb_per_s": x.bytes as f64 / x.seconds / MB, "of_raw": of_raw, "of_raw_min": lo,
                "of_raw_max": hi, "cpu_us_per_message": x.cpu_per_message() * 1e6,
                "of_raw_by_cpu": by_cpu,
            }))?;
        }
    }
    say!(rep, "\nPer-message CPU cost without transport (one thread):\n");
    say!(
        rep,
        "| protocol | batch E×T | bytes/message | encode_into | parse + validate (in place) | of which validate \
        | owned decode + validate (before) | replay insert | `Learner::accept` (all) | accept ceiling (messages/s) |"
    );
    say!(rep, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (protocol, e, t, len, c) in &costs {
        let us = |x: f64| format!("{:.1} µs", x * 1e6);
        say!(
            rep,
            "| {} | {e}×{t} | {len} | {} | {} | {} | {} | {} | {} | {:.0} |",
            protocol.as_str(),
            us(c.encode),
            us(c.parse),
            us(c.validate),
            us(c.decode),
            us(c.insert),
            us(c.accept),
            1.0 / c.accept
        );
        rep.record(json!({
            "part": "codec", "protocol": protocol.as_str(), "batch": format!("{e}x{t}"),
            "bytes_per_message": len, "encode_us": c.encode * 1e6, "parse_us": c.parse * 1e6,
            "decode_us": c.decode * 1e6,
            "validate_us": c.validate * 1e6, "insert_us": c.insert * 1e6, "accept_us": c.accept * 1e6,
            "accept_per_s": 1.0 / c.accept,
        }))?;
    }
    say!(rep);
    Ok(())
}

/// Mean seconds per message of each stage on the two ends, without transport.
#[derive(Clone, Copy, Debug, Default)]
struct Costs {
    encode: f64,
    /// `proto::parse_experience`: read in place and validate (what `accept` does).
    parse: f64,
    /// `proto::decode_experience`: the owned decode and validate (what `accept` did before).
    decode: f64,
    /// `proto::validate::experience` alone.
    validate: f64,
    /// `Replay::insert_batch` alone.
    insert: f64,
    /// `Learner::accept`: all of the above and the bookkeeping.
    accept: f64,
}

/// Inserts `batch` until every row of `replay`'s ring has been written once, so that later inserts
/// write to touched pages, as in a learner that has run for a while (its ring full and cycling).
fn fill(replay: &mut Replay, batch: &ExperienceBatch) {
    // a tuple brings at least one row, and the ring has two per tuple of capacity
    let cap = replay.capacity() as u64;
    while replay.inserted < 2 * cap {
        replay.insert_batch(&batch.view());
    }
}

/// Times each stage for about `secs` on `batches`, one message at a time.
fn codec_cost(
    learner: &mut Learner,
    mut batches: Vec<ExperienceBatch>,
    secs: f64,
    seq: &mut u64,
) -> anyhow::Result<Costs> {
    let (cfg, limits) = (&learner.cfg, proto::Limits::default());
    let (vs, h, d) = (cfg.task.view_size, cfg.task.horizon, cfg.belief_dim());
    let mut replay = Replay::new(cfg.learner.replay_capacity, vs, h, d);
    fill(&mut replay, &batches[0]);
    let (mut sum, mut n) = (Costs::default(), 0u32);
    let mut buf = Vec::new();
    let time = |acc: &mut f64, t: Instant| *acc += t.elapsed().as_secs_f64();
    let t0 = Instant::now();
    while n < 3 || t0.elapsed().as_secs_f64() < secs {
        let b = &mut batches[n as usize % DISTINCT_BATCHES];
        b.seq = *seq;
        *seq += 1;
        let t = Instant::now();
        proto::encode_into(b, &mut buf);
        time(&mut sum.encode, t);
        let t = Instant::now();
        let decoded = proto::decode_experience(&buf, &limits).map_err(|e| anyhow!("decoding: {e}"))?;
        time(&mut sum.decode, t);
        std::hint::black_box(&decoded);
        drop(decoded);
        let t = Instant::now();
        let view = proto::parse_experience(&buf, &limits).map_err(|e| anyhow!("reading: {e}"))?;
        time(&mut sum.parse, t);
        let t = Instant::now();
        proto::validate::experience_view(&view, &limits).map_err(|e| anyhow!("validating: {e}"))?;
        time(&mut sum.validate, t);
        let t = Instant::now();
        replay.insert_batch(&view);
        time(&mut sum.insert, t);
        let t = Instant::now();
        learner.accept(&buf, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected: {why}"))?;
        time(&mut sum.accept, t);
        n += 1;
    }
    let n = n as f64;
    Ok(Costs {
        encode: sum.encode / n,
        parse: sum.parse / n,
        decode: sum.decode / n,
        validate: sum.validate / n,
        insert: sum.insert / n,
        accept: sum.accept / n,
    })
}

// ---------------------------------------------------------------------------------------------
// 2. actor

/// One configuration of the actor table.
struct ActorRow {
    protocol: Protocol,
    belief: Condition,
    b: usize,
    /// "cold": the window starts with an empty shift cache; "warm": after `WARM_ENV_STEPS`.
    cache: &'static str,
    /// Share of the window's rows the shift cache answered (NaN for providers it passes by).
    hit_rate: f64,
    steps: u64,
    batches: u64,
    seconds: f64,
    inference: Duration,
    shift: Duration,
}

impl ActorRow {
    fn env_steps_per_s(&self) -> f64 {
        (self.steps * self.b as u64) as f64 / self.seconds
    }
}

/// Batch sizes of the actor table.
const ACTOR_B: [usize; 3] = [1, 16, 64];
/// Untimed env steps before the "warm" rows at the largest B: a running actor's shift cache
/// (`models::cache`) is warm, so the rows of its steady state come after this many.
const WARM_ENV_STEPS: u64 = 50_000;

fn actor_inference(rep: &mut Report, secs: f64, warm_env_steps: u64) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for protocol in [Protocol::Frozen, Protocol::Joint] {
        for belief in [Condition::Sb, Condition::NoBelief] {
            let mut cfg = config(protocol);
            cfg.condition = belief;
            cfg.actor.send_every = 16;
            let weights = stand_in_weights(&Trainers::new(&cfg, Device::Cpu)?)?;
            for b in ACTOR_B {
                eprintln!("[mbbench] 2. actor: protocol {}, belief {belief}, B = {b}", protocol.as_str());
                cfg.actor.num_envs = b;
                let mut core = loaded_actor(&cfg, &weights)?;
                for _ in 0..2 {
                    core.step()?; // first libtorch calls allocate
                }
                rows.push(time_actor(&mut core, protocol, belief, b, "cold", secs)?);
                if b == ACTOR_B[ACTOR_B.len() - 1] {
                    eprintln!("[mbbench] 2. actor: warming the shift cache for {warm_env_steps} env steps");
                    while core.env_steps < warm_env_steps {
                        core.step()?;
                    }
                    rows.push(time_actor(&mut core, protocol, belief, b, "warm", secs)?);
                }
            }
        }
    }
    say!(rep, "## 2. Actor: env steps/s with inference (`ActorCore::step`, unpaced, send_every 16)\n");
    say!(
        rep,
        "| protocol | belief | B | shift cache | hit rate | batched steps | batches | batched steps/s | env \
        steps/s | inference (ms, mean) | of which shift (ms) |"
    );
    say!(rep, "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        let per_step = |d: Duration| d.as_secs_f64() * 1e3 / r.steps as f64;
        let hits =
            if r.hit_rate.is_nan() { "—".to_string() } else { format!("{:.0} %", 100.0 * r.hit_rate) };
        say!(
            rep,
            "| {} | {} | {} | {} | {hits} | {} | {} | {:.1} | {:.0} | {:.3} | {:.3} |",
            r.protocol.as_str(),
            r.belief,
            r.b,
            r.cache,
            r.steps,
            r.batches,
            r.steps as f64 / r.seconds,
            r.env_steps_per_s(),
            per_step(r.inference),
            per_step(r.shift)
        );
        rep.record(json!({
            "part": "actor", "protocol": r.protocol.as_str(), "belief": r.belief.as_str(), "b": r.b,
            "cache": r.cache, "cache_hit_rate": if r.hit_rate.is_nan() { None } else { Some(r.hit_rate) },
            "batched_steps": r.steps, "batches": r.batches, "batched_steps_per_s": r.steps as f64 / r.seconds,
            "env_steps_per_s": r.env_steps_per_s(), "inference_ms": per_step(r.inference),
            "shift_ms": per_step(r.shift),
        }))?;
    }
    say!(rep);
    let b = ACTOR_B[ACTOR_B.len() - 1];
    for protocol in [Protocol::Frozen, Protocol::Joint] {
        for cache in ["cold", "warm"] {
            let rate = |belief| {
                rows.iter()
                    .find(|r| r.protocol == protocol && r.belief == belief && r.b == b && r.cache == cache)
                    .map_or(f64::NAN, ActorRow::env_steps_per_s)
            };
            let ratio = rate(Condition::Sb) / rate(Condition::NoBelief);
            say!(
                rep,
                "{}, {cache} cache: `sb` makes {:.1} % of `none`'s env steps/s at B = {b} (goal ≥ 25 %).",
                protocol.as_str(),
                100.0 * ratio
            );
            rep.record(json!({
                "part": "ratio", "name": "actor_sb_over_none", "protocol": protocol.as_str(), "b": b,
                "cache": cache, "value": ratio, "goal": 0.25,
            }))?;
        }
    }
    say!(rep);
    Ok(())
}

/// Times `core` for about `secs` (at least 3 steps) from where it is.
fn time_actor(
    core: &mut ActorCore,
    protocol: Protocol,
    belief: Condition,
    b: usize,
    cache: &'static str,
    secs: f64,
) -> anyhow::Result<ActorRow> {
    let before = core.cache_stats().unwrap_or_default();
    let mut row = ActorRow {
        protocol,
        belief,
        b,
        cache,
        hit_rate: f64::NAN,
        steps: 0,
        batches: 0,
        seconds: 0.0,
        inference: Duration::ZERO,
        shift: Duration::ZERO,
    };
    let t0 = Instant::now();
    while row.steps < 3 || t0.elapsed().as_secs_f64() < secs {
        let out = core.step()?;
        let t = out.timing.context("the actor acted randomly although its weights are loaded")?;
        row.inference += t.inference;
        row.shift += t.shift;
        row.batches += out.batch.is_some() as u64;
        row.steps += 1;
    }
    row.seconds = t0.elapsed().as_secs_f64();
    let after = core.cache_stats().unwrap_or_default();
    let (hits, misses) = (after.hits - before.hits, after.misses - before.misses);
    if hits + misses > 0 {
        row.hit_rate = hits as f64 / (hits + misses) as f64;
    }
    Ok(row)
}

// ---------------------------------------------------------------------------------------------
// 3. learner

/// One row of the learner table.
struct UpdateRow {
    protocol: Protocol,
    /// The JSON name: `world_model`, `bridge`, `dqn`, `dqn_mlp`, `iterate`.
    update: &'static str,
    /// What the table says.
    label: String,
    t: Timed,
    /// Whether `t.part` is the time spent drawing the sample: `replay.sample` (the gathered rows),
    /// or `replay.sample_indices` where the update reads from the ring itself (false: the row
    /// draws no samples of its own).
    samples: bool,
    /// Within-`iterate()` rates and exports (the `iterate` rows only).
    iterate: Option<IterateRates>,
}

/// What one `iterate()` measurement did per second.
#[derive(Clone, Copy, Debug)]
struct IterateRates {
    wm: f64,
    bridge: f64,
    dqn: f64,
    exports: u64,
}

/// What [`timed`] measured.
#[derive(Clone, Copy, Debug, Default)]
struct Timed {
    calls: u64,
    /// Wall-clock seconds.
    wall: f64,
    /// CPU seconds of this thread (libtorch runs on it: one intra-op thread).
    cpu: f64,
    /// Wall seconds of the part of each call that the calls reported.
    part: f64,
}

impl Timed {
    fn rate(&self) -> f64 {
        self.calls as f64 / self.wall
    }

    /// Milliseconds per call of `x` seconds in all.
    fn ms(&self, x: f64) -> f64 {
        1e3 * x / self.calls as f64
    }

    fn add(&mut self, o: Timed) {
        self.calls += o.calls;
        self.wall += o.wall;
        self.cpu += o.cpu;
        self.part += o.part;
    }
}

/// CPU time of the calling thread, in seconds.
fn thread_cpu_time() -> f64 {
    // SAFETY: clock_gettime only writes the struct it is given.
    let mut t: libc::timespec = unsafe { std::mem::zeroed() };
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) } != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Calls `f` until `secs` have passed (at least 3 times); `f` returns the seconds of whatever
/// part of it [`Timed::part`] sums (0 for none).
fn timed(secs: f64, mut f: impl FnMut() -> anyhow::Result<f64>) -> anyhow::Result<Timed> {
    let (t0, cpu0) = (Instant::now(), thread_cpu_time());
    let mut t = Timed::default();
    while t.calls < 3 || t0.elapsed().as_secs_f64() < secs {
        t.part += f()?;
        t.calls += 1;
    }
    t.wall = t0.elapsed().as_secs_f64();
    t.cpu = thread_cpu_time() - cpu0;
    Ok(t)
}

/// `replay.sample(n)` and the seconds it took.
fn timed_sample(replay: &Replay, n: usize, rng: &mut ChaCha8Rng) -> (learner::replay::Sample, f64) {
    let t = Instant::now();
    let sample = replay.sample(n, rng);
    (sample, t.elapsed().as_secs_f64())
}

/// A learner of `cfg` with the rate limiter opened and a full replay, as in a long run: `core`'s
/// batches until it holds `min_replay` tuples, then those batches again until the ring is full
/// (what is sampled costs the same whatever its content; how far apart in memory matters).
fn filled_learner(cfg: &RunConfig, core: &mut ActorCore) -> anyhow::Result<Learner> {
    let mut cfg = cfg.clone();
    cfg.learner.spi_tolerance = 1e12; // only compute bounds the rates here
    let mut learner = Learner::new(&cfg, Device::Cpu)?;
    let (want, cap) = (cfg.learner.min_replay.max(cfg.learner.batch_size), cfg.learner.replay_capacity);
    eprintln!(
        "[mbbench] 3. learner ({}): filling replay to {want} tuples, then cycling them to {cap}",
        cfg.protocol.as_str()
    );
    let mut batches = Vec::new();
    while learner.replay.len() < want {
        if let Some(b) = core.step()?.batch {
            learner.insert(b.clone(), Some(ACTOR_ID)).map_err(|why| anyhow!("rejected: {why}"))?;
            batches.push(b);
        }
    }
    for b in batches.iter().cycle() {
        if learner.replay.len() == cap {
            break;
        }
        learner.replay.insert_batch(&b.view());
    }
    Ok(learner)
}

/// `Learner::iterate` for `secs` (with the weight exports it asks for), as a row.
fn iterate_row(learner: &mut Learner, secs: f64) -> anyhow::Result<UpdateRow> {
    eprintln!("[mbbench] 3. learner ({}): iterate()", learner.cfg.protocol.as_str());
    let mut exports = 0u64;
    let mut iterate = |learner: &mut Learner| -> anyhow::Result<f64> {
        let it = learner.iterate()?;
        if !it.worked {
            bail!("iterate() did no work although the replay is full and the rate limiter open");
        }
        if it.broadcast {
            learner.broadcast()?;
            exports += 1;
        }
        Ok(0.0)
    };
    iterate(learner)?; // the first export of the frozen protocol carries all three models
    let before = learner.counters.clone();
    let t = timed(secs, || iterate(learner))?;
    let (c, l) = (&learner.counters, &learner.cfg.learner);
    let per_s = |after: u64, before: u64| (after - before) as f64 / t.wall;
    let ratios = match learner.cfg.protocol {
        Protocol::Joint => format!("ratios wm 1 / bridge 1/{} / DQN 1/{}", l.bridge_every, l.dqn_every),
        Protocol::Frozen => format!("DQN 1/{} only", l.dqn_every),
    };
    Ok(UpdateRow {
        protocol: learner.cfg.protocol,
        update: "iterate",
        label: format!("`iterate()` at {ratios} ({exports} weight exports)"),
        t,
        samples: false,
        iterate: Some(IterateRates {
            wm: per_s(c.wm_updates, before.wm_updates),
            bridge: per_s(c.bridge_updates, before.bridge_updates),
            dqn: per_s(c.dqn_updates, before.dqn_updates),
            exports,
        }),
    })
}

/// This process's resident memory with the frozen-protocol learner of part 3 alive.
struct LearnerRss {
    rss: u64,
    capacity: usize,
    filled: usize,
}

/// Times the learner under both protocols.
fn learner_updates(rep: &mut Report, secs: f64) -> anyhow::Result<LearnerRss> {
    let mut rows = joint_updates(secs)?;
    let (frozen, ratios, rss) = frozen_updates(secs)?;
    rows.extend(frozen);
    let cfg = config(Protocol::Frozen);
    let (bs, l) = (cfg.learner.batch_size, &cfg.learner);
    say!(
        rep,
        "## 3. Learner: updates/s (batch {bs}, default model sizes, belief `{}`, untrained models)\n",
        cfg.condition
    );
    say!(
        rep,
        "| protocol | update | updates | updates/s | ms per update | CPU ms per update (this thread) | of \
        which drawing the sample (ms) |"
    );
    say!(rep, "|---|---|---:|---:|---:|---:|---:|");
    for r in &rows {
        let t = &r.t;
        let sample_ms = r.samples.then(|| t.ms(t.part));
        say!(
            rep,
            "| {} | {} | {} | {:.1} | {:.2} | {:.2} | {} |",
            r.protocol.as_str(),
            r.label,
            t.calls,
            t.rate(),
            t.ms(t.wall),
            t.ms(t.cpu),
            sample_ms.map_or("—".into(), |x| format!("{x:.2}"))
        );
        let mut v = json!({
            "part": "learner", "protocol": r.protocol.as_str(), "update": r.update, "batch": bs,
            "updates": t.calls, "updates_per_s": t.rate(), "ms_per_update": t.ms(t.wall),
            "cpu_ms_per_update": t.ms(t.cpu), "sample_ms": sample_ms,
        });
        if let Some(it) = r.iterate {
            v["wm_updates_per_s"] = json!(it.wm);
            v["bridge_updates_per_s"] = json!(it.bridge);
            v["dqn_updates_per_s"] = json!(it.dqn);
            v["weight_exports"] = json!(it.exports);
            v["env_steps_per_s_sustained"] = json!(it.dqn * bs as f64 / l.samples_per_insert);
        }
        rep.record(v)?;
    }
    say!(rep);
    for r in rows.iter().filter(|r| r.iterate.is_some()) {
        let it = r.iterate.expect("filtered");
        let updates = match r.protocol {
            Protocol::Joint => {
                format!("{:.1} world-model, {:.1} bridge and {:.1} DQN", it.wm, it.bridge, it.dqn)
            }
            Protocol::Frozen => format!("{:.1} DQN (world model and bridge frozen)", it.dqn),
        };
        say!(
            rep,
            "Within `iterate()` ({}): {updates} updates/s; the DQN consumes {:.0} samples/s, so with \
            `samples_per_insert` {} the learner keeps up with about {:.0} env steps/s.\n",
            r.protocol.as_str(),
            it.dqn * bs as f64,
            l.samples_per_insert,
            it.dqn * bs as f64 / l.samples_per_insert,
        );
    }
    let (lo, hi) = range(&ratios);
    let frozen = |u| rows.iter().find(|r| r.protocol == Protocol::Frozen && r.update == u).map(|r| r.t);
    let (dqn, mlp) =
        (frozen("dqn").context("no frozen dqn row")?, frozen("dqn_mlp").context("no dqn_mlp row")?);
    let (ratio, by_cpu) =
        (dqn.rate() / mlp.rate(), (mlp.cpu / mlp.calls as f64) / (dqn.cpu / dqn.calls as f64));
    say!(
        rep,
        "frozen: the DQN update with stored beliefs makes {:.0} % of the bare MLP update's rate \
        ({:.0}–{:.0} % over {} alternating rounds; {:.0} % by CPU per update; goal ≥ 80 %).\n",
        100.0 * ratio,
        100.0 * lo,
        100.0 * hi,
        ratios.len(),
        100.0 * by_cpu
    );
    rep.record(json!({
        "part": "ratio", "name": "dqn_over_dqn_mlp", "protocol": "frozen", "value": ratio,
        "min": lo, "max": hi, "rounds": ratios.len(), "by_cpu": by_cpu, "goal": 0.8,
    }))?;
    Ok(rss)
}

/// The joint protocol's rows: each update alone on `replay.sample(64)`, then `iterate()`.
fn joint_updates(secs: f64) -> anyhow::Result<Vec<UpdateRow>> {
    let mut cfg = config(Protocol::Joint);
    cfg.learner.wm_warmup = 0;
    // an actor acting randomly (no weights) fills the replay: the joint protocol ships no beliefs
    let mut learner = filled_learner(&cfg, &mut ActorCore::new(&cfg, ACTOR_ID, 1, Device::Cpu)?)?;
    let bs = cfg.learner.batch_size;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rows = Vec::new();
    type Step = fn(&mut Trainers, &learner::replay::Sample) -> anyhow::Result<()>;
    let steps: [(&'static str, &str, Step); 3] = [
        ("world_model", "world model", |t, s| {
            t.wm_step(s);
            Ok(())
        }),
        ("bridge", "bridge", |t, s| {
            t.bridge_step(s);
            Ok(())
        }),
        ("dqn", "DQN (features of s and s′ recomputed + update)", |t, s| {
            t.dqn_step(s)?;
            Ok(())
        }),
    ];
    for (update, label, step) in steps {
        eprintln!("[mbbench] 3. learner (joint): {label}");
        let mut call = || {
            let (sample, sampling) = timed_sample(&learner.replay, bs, &mut rng);
            step(&mut learner.trainers, &sample)?;
            anyhow::Ok(sampling)
        };
        call()?; // first libtorch calls allocate
        let t = timed(secs, call)?;
        rows.push(UpdateRow {
            protocol: cfg.protocol,
            update,
            label: label.into(),
            t,
            samples: true,
            iterate: None,
        });
    }
    rows.push(iterate_row(&mut learner, secs)?);
    Ok(rows)
}

/// The frozen protocol's rows: the DQN update with stored beliefs and the bare MLP update in
/// alternating rounds, then `iterate()`; the ratio of their rates per round; and this process's
/// memory with that learner alive.
fn frozen_updates(secs: f64) -> anyhow::Result<(Vec<UpdateRow>, Vec<f64>, LearnerRss)> {
    let mut cfg = config(Protocol::Frozen);
    cfg.actor.num_envs = 64;
    // an `sb` actor with the learner's (frozen, untrained) models ships the beliefs
    let weights = stand_in_weights(&Trainers::new(&cfg, Device::Cpu)?)?;
    let mut learner = filled_learner(&cfg, &mut loaded_actor(&cfg, &weights)?)?;
    let bs = cfg.learner.batch_size;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // the bare MLP update: the same network and optimiser on ready tensors of the same shape
    let mut mlp = Dqn::new(cfg.dqn.clone(), Device::Cpu)?;
    let (b, d) = (bs as i64, cfg.dqn.input_dim as i64);
    let opts = (Kind::Float, Device::Cpu);
    let batch = DqnBatch {
        obs: Tensor::randn([b, d], opts),
        action: Tensor::randint(cfg.dqn.n_actions as i64, [b], (Kind::Int64, Device::Cpu)),
        reward: Tensor::randn([b], opts),
        next_obs: Tensor::randn([b, d], opts),
        terminated: Tensor::zeros([b], opts),
        discount: None,
        weights: None,
    };
    // as `iterate()` does it: indices, then the update reads its columns from the ring
    let mut dqn_step = || {
        let t = Instant::now();
        let pairs = learner.replay.sample_pairs(bs, &mut rng);
        let drawing = t.elapsed().as_secs_f64();
        learner.trainers.dqn_step_at(learner.replay.rows(), &pairs)?;
        anyhow::Ok(drawing)
    };
    let mut mlp_step = || {
        let _flush = FlushSubnormals::on(); // the floating-point mode `dqn_step` updates in
        mlp.train_step(&batch);
        anyhow::Ok(0.0)
    };
    dqn_step()?; // first libtorch calls allocate
    mlp_step()?;
    let (mut dqn, mut bare, mut ratios) =
        (Timed::default(), Timed::default(), Vec::with_capacity(LEARNER_ROUNDS));
    for round in 0..LEARNER_ROUNDS {
        eprintln!("[mbbench] 3. learner (frozen): DQN with stored beliefs vs bare MLP, round {}", round + 1);
        let x = timed(secs / LEARNER_ROUNDS as f64, &mut dqn_step)?;
        let y = timed(secs / LEARNER_ROUNDS as f64, &mut mlp_step)?;
        ratios.push(x.rate() / y.rate());
        dqn.add(x);
        bare.add(y);
    }
    let row = |update, label: String, t, samples| UpdateRow {
        protocol: Protocol::Frozen,
        update,
        label,
        t,
        samples,
        iterate: None,
    };
    let rows = vec![
        row(
            "dqn",
            format!(
                "DQN (stored beliefs{} of s and s′ read from the ring + update)",
                if cfg.dqn.pose_features { " and pose features" } else { "" }
            ),
            dqn,
            true,
        ),
        row(
            "dqn_mlp",
            format!("bare MLP: `Dqn::train_step` on ready random tensors [{b}, {d}]"),
            bare,
            false,
        ),
        iterate_row(&mut learner, secs)?,
    ];
    let rss = LearnerRss {
        rss: node::metrics::rss_bytes(),
        capacity: cfg.learner.replay_capacity,
        filled: learner.replay.len(),
    };
    Ok((rows, ratios, rss))
}

// ---------------------------------------------------------------------------------------------
// 4. memory

/// Resident memory of a process from `/proc/<pid>/status`, in bytes.
#[derive(Clone, Copy, Debug, Default)]
struct Mem {
    /// `VmRSS`: resident now.
    rss: u64,
    /// `VmHWM`: the most resident so far.
    hwm: u64,
    /// `RssAnon`: private memory (heap, tensors, replay); what each more process adds.
    anon: u64,
    /// `RssFile`: mapped files (mostly libtorch's libraries), shared between processes.
    file: u64,
}

impl Mem {
    fn of(pid: &str) -> Option<Mem> {
        let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let field = |name: &str| {
            text.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<u64>().ok())
                .map(|kb| kb * 1024)
        };
        Some(Mem {
            rss: field("VmRSS:")?,
            hwm: field("VmHWM:")?,
            anon: field("RssAnon:")?,
            file: field("RssFile:")?,
        })
    }

    fn max(self, o: Mem) -> Mem {
        Mem {
            rss: self.rss.max(o.rss),
            hwm: self.hwm.max(o.hwm),
            anon: self.anon.max(o.anon),
            file: self.file.max(o.file),
        }
    }
}

/// Peak memory of one actor process run to completion.
struct ActorRun {
    peak: Mem,
    samples: u32,
    seconds: f64,
}

/// Runs the real `actor` binary for `steps` unpaced batched steps of 16 environments and samples
/// its memory every 10 ms. Zenoh 1.10 will not open a client session while no endpoint answers
/// (`connect/exit_on_failure` only applies to peers), so a bare peer session of this process
/// listens where the actor connects; with `weights` it also answers the latest-weights query as the
/// learner does, so that the actor runs its `sb` inference instead of acting randomly. Like a
/// learner's rate limiter with room to spare, it sends the actor a Release every 500 ms (an actor
/// starts held until its learner paces it).
fn run_actor(exe: &Path, steps: u64, weights: bool) -> anyhow::Result<ActorRun> {
    // without weights the frozen protocol's actor would wait for them without stepping
    let protocol = if weights { Protocol::Frozen } else { Protocol::Joint };
    let cfg = config(protocol);
    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    let port = free_port()?;
    let connect = format!("tcp/127.0.0.1:{port}");
    // a memory measurement: the session is open (the actor is started with --insecure too)
    let stand_in = node::net::open(&Join::Listen(vec![connect.clone()]), &Security::Insecure)?;
    let queryable = if weights {
        let latest: Vec<_> = stand_in_weights(&Trainers::new(&cfg, Device::Cpu)?)?
            .iter()
            .map(|msg| (keys.weights_latest(msg.model), proto::encode(msg)))
            .collect();
        let q = stand_in
            .declare_queryable(keys.weights_latest_all())
            .callback(move |query| {
                for (key, bytes) in &latest {
                    let _ = query.reply(key.clone(), bytes.clone()).wait();
                }
            })
            .wait()
            .map_err(|e| anyhow!("declaring the latest-weights queryable: {e}"))?;
        Some(q)
    } else {
        None
    };
    let base = std::env::temp_dir().join(format!("mbbench-actor-{}-{weights}", std::process::id()));
    let (metrics_file, log_file) = (base.with_extension("addr"), base.with_extension("log"));
    let log = std::fs::File::create(&log_file).with_context(|| format!("creating {}", log_file.display()))?;
    let max_steps = steps.to_string();
    let mut child = Command::new(exe)
        .args(["--connect", connect.as_str(), "--max-steps", max_steps.as_str(), "--insecure"])
        .args(["--set", "actor.steps_per_second=0", "--set", "actor.num_envs=16"])
        .args((protocol == Protocol::Joint).then_some("--joint"))
        .arg("--metrics-file")
        .arg(&metrics_file)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id().to_string();
    let (mut peak, mut samples) = (Mem::default(), 0u32);
    let t0 = Instant::now();
    let release = proto::encode(&proto::Control::new(&cfg.run_id, proto::ControlCommand::Release));
    let mut released = None::<Instant>;
    let status = loop {
        if released.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            let _ = stand_in.put(keys.ctl(proto::CtlTarget::All), release.clone()).wait();
            released = Some(Instant::now());
        }
        if let Some(m) = Mem::of(&pid) {
            peak = peak.max(m);
            samples += 1;
        }
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            let _ = child.wait();
            bail!("the actor did not finish {steps} steps within 120 s; its log is {}", log_file.display());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let seconds = t0.elapsed().as_secs_f64();
    drop(queryable);
    let _ = stand_in.close().wait();
    let _ = std::fs::remove_file(&metrics_file);
    let err = std::fs::read_to_string(&log_file).unwrap_or_default();
    let _ = std::fs::remove_file(&log_file);
    if !status.success() {
        bail!("the actor exited with {status}; its log:\n{err}");
    }
    if weights && (err.contains("not applied") || err.contains("refused")) {
        bail!("the actor did not take the stand-in's weights; its log:\n{err}");
    }
    Ok(ActorRun { peak, samples, seconds })
}

fn memory(rep: &mut Report, learner_rss: Option<LearnerRss>, quick: bool) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the mbbench executable")?.with_file_name("actor");
    if !exe.is_file() {
        bail!(
            "the actor binary is missing at {}: build it beside mbbench (cargo build --release -p harness \
            -p actor --bins)",
            exe.display()
        );
    }
    let mut rows = Vec::new();
    for (weights, steps) in [(false, 300), (true, if quick { 20 } else { 300 })] {
        eprintln!("[mbbench] 4. memory: {} ({steps} steps, weights: {weights})", exe.display());
        rows.push((weights, steps, run_actor(&exe, steps, weights)?));
    }
    let me = Mem::of("self").context("reading /proc/self/status")?;
    let mib = |x: u64| x as f64 / MIB;
    say!(rep, "## 4. Memory per process (RSS)\n");
    say!(
        rep,
        "| process | RSS (MiB) | peak RSS, VmHWM (MiB) | private, RssAnon (MiB) | shared files, RssFile \
        (MiB) | how |"
    );
    say!(rep, "|---|---:|---:|---:|---:|---|");
    for (weights, steps, r) in rows {
        let what = if weights {
            "frozen protocol, weights from a stand-in queryable: `sb` inference every step"
        } else {
            "`--joint`, no learner: random actions, models built"
        };
        say!(
            rep,
            "| actor (`actor --max-steps {steps}`, 16 envs, unpaced; {what}) | {:.1} | {:.1} | {:.1} | {:.1} | \
            largest of {} samples of /proc/<pid>/status over its {:.1} s |",
            mib(r.peak.rss),
            mib(r.peak.hwm),
            mib(r.peak.anon),
            mib(r.peak.file),
            r.samples,
            r.seconds
        );
        rep.record(json!({
            "part": "memory", "process": "actor", "protocol": if weights { "frozen" } else { "joint" },
            "weights": weights, "steps": steps, "rss_mib": mib(r.peak.rss), "hwm_mib": mib(r.peak.hwm),
            "anon_mib": mib(r.peak.anon), "file_mib": mib(r.peak.file), "samples": r.samples,
            "seconds": r.seconds,
        }))?;
    }
    if let Some(l) = learner_rss {
        say!(
            rep,
            "| learner-like (this process at the end of part 3: frozen-protocol trainers, replay capacity {} \
            tuples with beliefs, {} filled; plus parts 1–2) | {:.1} | {:.1} | {:.1} | {:.1} | \
            /proc/self/status (RSS at the end of part 3; the rest now) |",
            l.capacity,
            l.filled,
            mib(l.rss),
            mib(me.hwm),
            mib(me.anon),
            mib(me.file)
        );
        rep.record(json!({
            "part": "memory", "process": "learner_like", "protocol": "frozen",
            "replay_capacity": l.capacity, "replay_filled": l.filled, "rss_mib": mib(l.rss),
            "hwm_mib": mib(me.hwm), "anon_mib": mib(me.anon), "file_mib": mib(me.file),
        }))?;
    }
    say!(rep);
    Ok(())
}
