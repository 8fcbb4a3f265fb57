//! `mbbench`: what the distributed system costs, printed as markdown tables (docs/PERFORMANCE.md,
//! "Distributed system"). One run measures, on this machine and with the reference in the same run:
//!
//! 1. **Transport overhead.** Two Zenoh sessions in this process over TCP loopback, laid out as a
//!    real run is (the subscriber a listening peer like the embedded learner, the publisher a client
//!    like an actor, `CongestionControl::Block`, a `FifoChannel` of 256 drained by one thread).
//!    RAW publishes random payloads of exactly an experience batch's encoded size (a new buffer per
//!    message, as any producer of new data) and its subscriber takes each payload contiguous. In
//!    WIRE and OURS the publisher encodes each batch with `proto::encode` and moves the buffer into
//!    the put (as the actor does); WIRE's subscriber decodes and validates it (`proto`, our layer
//!    alone), OURS's calls `Learner::accept` (decode, validate, the run/actor/sequence checks,
//!    replay insert, metrics: what the learner does with each message).
//!    The ratio WIRE/RAW is the share of the raw transport that our layer leaves (the goal is
//!    ≥ 80 %); OURS/RAW adds the learner's storage. The clock stops when the subscriber has taken
//!    every message the publisher sent (Block loses none), so rates are end to end. RAW, WIRE and
//!    OURS alternate in short rounds so that other load on the machine falls on all alike, and
//!    the process's CPU time per message is
//!    reported beside the rate: on a machine with fewer cores than busy threads the ratio of CPU
//!    per message is the ratio that rates converge to. A second table splits the CPU cost of one
//!    message without transport into encode, decode, validate and replay insert.
//! 2. **Actor env steps/s with inference.** `ActorCore::step` (B environments, one batched
//!    inference: world-model belief, perspective shift, Q-network) with untrained but loaded weights,
//!    for the `sb` condition and for `none` (no shift) as the cheap reference. This is the actor's
//!    ceiling when `actor.steps_per_second` does not pace it.
//! 3. **Learner updates/s.** Each of the three updates alone on `replay.sample(64)`, then
//!    `Learner::iterate` at the default ratios (world model 1, bridge 1/2, DQN 1 per iteration,
//!    weights exported every `broadcast_every` iterations), with the rate limiter opened so that
//!    only compute bounds it. The DQN update includes the belief features of s and s' under the
//!    current models, which is where its time goes with `sb`.
//! 4. **Memory per process.** Peak RSS of the real `actor` binary, once acting randomly (no
//!    weights) and once with weights served by a stand-in latest-weights queryable so that it runs
//!    its `sb` inference, split into private memory (what each more actor costs) and mapped files
//!    (libtorch, shared by every process on the host); and this process's RSS after part 3 as a
//!    stand-in for the learner (models, optimisers and a default-sized replay).
//!
//! Usage: `mbbench [--seconds S] [--quick]`; the `actor` binary must sit next to this one
//! (`cargo build --release -p harness -p actor --bins`).

use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use actor::ActorCore;
use anyhow::{Context, anyhow, bail};
use clap::Parser;
use learner::core::Learner;
use learner::replay::Replay;
use learner::trainer::Trainers;
use models::belief::Condition;
use node::RunConfig;
use node::net::Join;
use proto::ModelId;
use proto::{ExperienceBatch, Keys};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Device;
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
    /// Run only these parts (transport, actor, learner, memory; repeatable; default all).
    #[arg(long, value_parser = ["transport", "actor", "learner", "memory"])]
    only: Vec<String>,
}

/// Experience batch shapes (E streams × T steps) of the transport table; views and plans are the
/// task's defaults (5 × 5, 8 steps).
const SHAPES: [(usize, usize); 3] = [(16, 16), (64, 16), (16, 64)];
/// Messages per timed transfer at most (the clock usually stops first).
const MAX_MESSAGES: u64 = 200_000;
/// Alternating RAW / OURS rounds per batch shape.
const ROUNDS: usize = 4;
/// Untimed messages before each timed transfer.
const WARMUP_MESSAGES: u64 = 64;
/// Distinct real batches per shape the publisher cycles through.
const DISTINCT_BATCHES: usize = 8;
/// The actor id every benchmark batch carries.
const ACTOR_ID: u32 = 0;
const MB: f64 = 1e6;
const MIB: f64 = 1024.0 * 1024.0;

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let secs = if args.quick { 0.2 } else { args.seconds };
    if secs.is_nan() || secs <= 0.0 {
        bail!("--seconds must be positive, got {secs}");
    }
    tch::set_num_threads(1);
    machine_facts(secs, args.quick);
    let part = |name: &str| args.only.is_empty() || args.only.iter().any(|p| p == name);
    if part("transport") {
        transport(secs)?;
    }
    if part("actor") {
        actor_inference(secs)?;
    }
    // the learner-like RSS row of part 4 is this process after part 3
    let learner_rss = if part("learner") { Some(learner_updates(secs)?) } else { None };
    if part("memory") {
        memory(learner_rss, args.quick)?;
    }
    Ok(())
}

fn machine_facts(secs: f64, quick: bool) {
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
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load = load.split_whitespace().take(3).collect::<Vec<_>>().join(" ");
    println!("# mbbench\n");
    println!(
        "{date}; nproc {cores}; {cpu}; load average {load} at the start; {secs} s per measurement{}; \
        libtorch 1 thread, CPU\n",
        if quick { " (--quick)" } else { "" }
    );
}

/// The run config every part starts from: the defaults (PersonFollowing-9x9, 5 × 5 views, 8-step
/// plans, belief `sb`).
/// The benches' run: the joint protocol's data path (observations without shipped beliefs, the
/// DQN recomputing them), as these tables have always measured it.
fn base_config() -> RunConfig {
    RunConfig { protocol: node::Protocol::Joint, ..RunConfig::default() }
}

/// `n` real experience batches of E × T from an actor acting randomly (no weights loaded).
fn real_batches(e: usize, t: usize, n: usize) -> anyhow::Result<Vec<ExperienceBatch>> {
    let mut cfg = base_config();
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
    fn open(keys: &Keys) -> anyhow::Result<Link> {
        let port = free_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let sub_session = node::net::open(&Join::Listen(vec![endpoint.clone()]))?;
        let subscriber = sub_session
            .declare_subscriber(keys.experience_all())
            .with(FifoChannel::new(256))
            .wait()
            .map_err(|e| anyhow!("declaring the benchmark subscriber: {e}"))?;
        let pub_session = node::net::open(&Join::Connect(vec![endpoint]))?;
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

fn transport(secs: f64) -> anyhow::Result<()> {
    let cfg = base_config();
    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    eprintln!("[mbbench] 1. transport: opening two Zenoh sessions over TCP loopback");
    let link = Link::open(&keys)?;
    let mut learner = Learner::new(&cfg, Device::Cpu)?;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut seq = 0u64; // one increasing sequence across all transfers: the learner counts gaps
    let mut rows = Vec::new();
    let mut costs = Vec::new();
    for (e, t) in SHAPES {
        eprintln!("[mbbench] 1. transport: {e}×{t}");
        let batches = real_batches(e, t, DISTINCT_BATCHES)?;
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
        // WIRE: our layer alone — decode with the bounded decoder, validate (what every received
        // message costs before the learner stores it)
        let wire = |batches: Vec<ExperienceBatch>, max: u64, secs: f64, seq: u64| {
            let limits = proto::Limits::default();
            let take = |s: &Sample| {
                let b = proto::decode_experience(&s.payload().to_bytes(), &limits)
                    .map_err(|e| anyhow!("rejected: {e}"))?;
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
        rows.push((e, t, len, paths));
        costs.push((e, t, len, codec_cost(&mut learner, batches, secs / 2.0, &mut seq)?));
    }
    link.close();

    println!("## 1. Transport: actor → learner experience vs raw Zenoh (TCP loopback, one process)\n");
    println!(
        "| batch E×T | bytes/message | path | messages | messages/s | env steps/s | MB/s | of RAW \
        (range over {ROUNDS} rounds) | CPU per message (µs, whole process) | of RAW by CPU |"
    );
    println!("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|");
    for (e, t, len, paths) in &rows {
        let raw = &paths[0].total;
        for (name, p) in ["RAW", "WIRE", "OURS"].into_iter().zip(paths) {
            let x = &p.total;
            let (ratio, by_cpu) = if name == "RAW" {
                ("—".into(), "—".into())
            } else {
                let lo = p.ratios.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = p.ratios.iter().copied().fold(0.0, f64::max);
                (
                    format!("{:.0} % ({:.0}–{:.0} %)", 100.0 * x.rate() / raw.rate(), 100.0 * lo, 100.0 * hi),
                    format!("{:.0} %", 100.0 * raw.cpu_per_message() / x.cpu_per_message()),
                )
            };
            println!(
                "| {e}×{t} | {len} | {name} | {} | {:.0} | {:.0} | {:.1} | {ratio} | {:.1} | {by_cpu} |",
                x.messages,
                x.rate(),
                x.rate() * (e * t) as f64,
                x.bytes as f64 / x.seconds / MB,
                x.cpu_per_message() * 1e6,
            );
        }
    }
    println!("\nPer-message CPU cost without transport (one thread):\n");
    println!(
        "| batch E×T | bytes/message | encode_into | decode + validate | of which validate | replay insert \
        | `Learner::accept` (all) | accept ceiling (messages/s) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for (e, t, len, c) in &costs {
        let us = |x: f64| format!("{:.1} µs", x * 1e6);
        println!(
            "| {e}×{t} | {len} | {} | {} | {} | {} | {} | {:.0} |",
            us(c.encode),
            us(c.decode),
            us(c.validate),
            us(c.insert),
            us(c.accept),
            1.0 / c.accept
        );
    }
    println!();
    Ok(())
}

/// Mean seconds per message of each stage on the two ends, without transport.
#[derive(Clone, Copy, Debug, Default)]
struct Costs {
    encode: f64,
    /// `proto::decode_experience`: decode and validate.
    decode: f64,
    /// `proto::validate::experience` alone.
    validate: f64,
    /// `Replay::insert_batch` alone.
    insert: f64,
    /// `Learner::accept`: all of the above and the bookkeeping.
    accept: f64,
}

/// Times each stage for about `secs` on `batches`, one message at a time.
fn codec_cost(
    learner: &mut Learner,
    mut batches: Vec<ExperienceBatch>,
    secs: f64,
    seq: &mut u64,
) -> anyhow::Result<Costs> {
    let (cfg, limits) = (&learner.cfg, proto::Limits::default());
    let mut replay = Replay::new(cfg.learner.replay_capacity, cfg.task.view_size, cfg.task.horizon, 0);
    // fill the ring once, so that the timed inserts write to touched pages as a running learner does
    while replay.inserted < cfg.learner.replay_capacity as u64 {
        replay.insert_batch(&batches[0]);
    }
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
        let t = Instant::now();
        proto::validate::experience(&decoded, &limits).map_err(|e| anyhow!("validating: {e}"))?;
        time(&mut sum.validate, t);
        let t = Instant::now();
        replay.insert_batch(&decoded);
        time(&mut sum.insert, t);
        let t = Instant::now();
        learner.accept(&buf, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected: {why}"))?;
        time(&mut sum.accept, t);
        n += 1;
    }
    let n = n as f64;
    Ok(Costs {
        encode: sum.encode / n,
        decode: sum.decode / n,
        validate: sum.validate / n,
        insert: sum.insert / n,
        accept: sum.accept / n,
    })
}

// ---------------------------------------------------------------------------------------------
// 2. actor

fn actor_inference(secs: f64) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for belief in [Condition::Sb, Condition::NoBelief] {
        let mut cfg = base_config();
        cfg.belief = belief;
        cfg.actor.send_every = 16;
        let trainers = Trainers::new(&cfg, Device::Cpu)?;
        let weights =
            ModelId::ALL.iter().map(|&m| trainers.message(m, 1)).collect::<anyhow::Result<Vec<_>>>()?;
        for b in [1, 16, 64] {
            eprintln!("[mbbench] 2. actor: belief {belief}, B = {b}");
            cfg.actor.num_envs = b;
            let mut core = ActorCore::new(&cfg, ACTOR_ID, 1, Device::Cpu)?;
            for msg in &weights {
                core.models
                    .apply(msg)
                    .with_context(|| format!("loading {} weights into the actor", msg.model))?;
            }
            if !core.models.ready(cfg.belief) {
                bail!("the actor's models are not ready after loading all three weights messages");
            }
            for _ in 0..2 {
                core.step()?; // first libtorch calls allocate
            }
            let (mut steps, mut batches, mut inference, mut shift) =
                (0u64, 0u64, Duration::ZERO, Duration::ZERO);
            let t0 = Instant::now();
            while steps < 3 || t0.elapsed().as_secs_f64() < secs {
                let out = core.step()?;
                let t = out.timing.context("the actor acted randomly although its weights are loaded")?;
                inference += t.inference;
                shift += t.shift;
                batches += out.batch.is_some() as u64;
                steps += 1;
            }
            let s = t0.elapsed().as_secs_f64();
            rows.push((
                belief,
                b,
                steps,
                batches,
                steps as f64 / s,
                inference / steps as u32,
                shift / steps as u32,
            ));
        }
    }
    println!("## 2. Actor: env steps/s with inference (`ActorCore::step`, unpaced, send_every 16)\n");
    println!(
        "| belief | B | batched steps | batches | batched steps/s | env steps/s | inference (ms, mean) | of \
        which shift (ms) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for (belief, b, steps, batches, rate, inf, sh) in rows {
        println!(
            "| {belief} | {b} | {steps} | {batches} | {rate:.1} | {:.0} | {:.3} | {:.3} |",
            rate * b as f64,
            inf.as_secs_f64() * 1e3,
            sh.as_secs_f64() * 1e3
        );
    }
    println!();
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 3. learner

/// Times the learner; returns this process's RSS afterwards (bytes).
fn learner_updates(secs: f64) -> anyhow::Result<u64> {
    let mut cfg = base_config();
    cfg.learner.wm_warmup = 0;
    cfg.learner.spi_tolerance = 1e12; // only compute bounds the rates here
    let mut learner = Learner::new(&cfg, Device::Cpu)?;
    eprintln!("[mbbench] 3. learner: filling replay to {} tuples", cfg.learner.min_replay);
    let mut core = ActorCore::new(&cfg, ACTOR_ID, 1, Device::Cpu)?;
    while learner.replay.len() < cfg.learner.min_replay.max(cfg.learner.batch_size) {
        if let Some(b) = core.step()?.batch {
            learner.insert(b, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected: {why}"))?;
        }
    }
    let bs = cfg.learner.batch_size;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rows = Vec::new();
    for name in ["world model", "bridge", "DQN (features of s and s′ + update)"] {
        eprintln!("[mbbench] 3. learner: {name}");
        let step = |learner: &mut Learner, rng: &mut ChaCha8Rng| -> anyhow::Result<()> {
            let sample = learner.replay.sample(bs, rng);
            let t = &mut learner.trainers;
            match name {
                "world model" => {
                    t.wm_step(&sample);
                }
                "bridge" => {
                    t.bridge_step(&sample);
                }
                _ => {
                    t.dqn_step(&sample)?;
                }
            }
            Ok(())
        };
        step(&mut learner, &mut rng)?;
        let (mut n, t0) = (0u64, Instant::now());
        while n < 3 || t0.elapsed().as_secs_f64() < secs {
            step(&mut learner, &mut rng)?;
            n += 1;
        }
        rows.push((name.to_string(), n, n as f64 / t0.elapsed().as_secs_f64()));
    }
    eprintln!("[mbbench] 3. learner: iterate()");
    let before = learner.counters.clone();
    let (mut n, mut exports, t0) = (0u64, 0u64, Instant::now());
    while n < 3 || t0.elapsed().as_secs_f64() < secs {
        let it = learner.iterate()?;
        if !it.worked {
            bail!("iterate() did no work although the replay is full and the rate limiter open");
        }
        if it.broadcast {
            learner.broadcast()?;
            exports += 1;
        }
        n += 1;
    }
    let s = t0.elapsed().as_secs_f64();
    let c = &learner.counters;
    let l = &cfg.learner;
    println!("## 3. Learner: updates/s (batch {bs}, default model sizes, belief `{}`)\n", cfg.belief);
    println!("| update | updates | updates/s | ms per update |");
    println!("|---|---:|---:|---:|");
    for (name, n, rate) in &rows {
        println!("| {name} | {n} | {rate:.1} | {:.1} |", 1e3 / rate);
    }
    println!(
        "| `iterate()` at ratios wm 1 / bridge 1/{} / DQN 1/{} ({exports} weight exports) | {n} | {:.1} | \
        {:.1} |",
        l.bridge_every,
        l.dqn_every,
        n as f64 / s,
        1e3 * s / n as f64
    );
    println!(
        "\nWithin `iterate()`: {:.1} world-model, {:.1} bridge and {:.1} DQN updates/s; the DQN consumes \
        {:.0} samples/s, so with `samples_per_insert` {} the learner keeps up with about {:.0} env \
        steps/s.\n",
        (c.wm_updates - before.wm_updates) as f64 / s,
        (c.bridge_updates - before.bridge_updates) as f64 / s,
        (c.dqn_updates - before.dqn_updates) as f64 / s,
        (c.dqn_updates - before.dqn_updates) as f64 * bs as f64 / s,
        l.samples_per_insert,
        (c.dqn_updates - before.dqn_updates) as f64 * bs as f64 / s / l.samples_per_insert,
    );
    Ok(node::metrics::rss_bytes())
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
/// learner does, so that the actor runs its `sb` inference instead of acting randomly.
fn run_actor(exe: &std::path::Path, steps: u64, weights: bool) -> anyhow::Result<ActorRun> {
    let cfg = base_config();
    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    let port = free_port()?;
    let connect = format!("tcp/127.0.0.1:{port}");
    let stand_in = node::net::open(&Join::Listen(vec![connect.clone()]))?;
    let queryable = if weights {
        let trainers = Trainers::new(&cfg, Device::Cpu)?;
        let mut latest = Vec::new();
        for model in ModelId::ALL {
            latest.push((keys.weights_latest(model), proto::encode(&trainers.message(model, 1)?)));
        }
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
        .args(["--connect", connect.as_str(), "--max-steps", max_steps.as_str()])
        .args(["--set", "actor.steps_per_second=0", "--set", "actor.num_envs=16", "--metrics-file"])
        .arg(&metrics_file)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id().to_string();
    let (mut peak, mut samples) = (Mem::default(), 0u32);
    let t0 = Instant::now();
    let status = loop {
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

fn memory(learner_rss: Option<u64>, quick: bool) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the mbbench executable")?.with_file_name("actor");
    if !exe.is_file() {
        bail!(
            "the actor binary is missing at {}: build it beside mbbench (cargo build --release -p learner \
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
    let mib = |x: u64| format!("{:.1}", x as f64 / MIB);
    println!("## 4. Memory per process (RSS)\n");
    println!(
        "| process | RSS (MiB) | peak RSS, VmHWM (MiB) | private, RssAnon (MiB) | shared files, RssFile \
        (MiB) | how |"
    );
    println!("|---|---:|---:|---:|---:|---|");
    for (weights, steps, r) in rows {
        let what = if weights {
            "weights from a stand-in queryable: `sb` inference every step"
        } else {
            "no learner: random actions, models built"
        };
        println!(
            "| actor (`actor --max-steps {steps}`, 16 envs, unpaced; {what}) | {} | {} | {} | {} | largest \
            of {} samples of /proc/<pid>/status over its {:.1} s |",
            mib(r.peak.rss),
            mib(r.peak.hwm),
            mib(r.peak.anon),
            mib(r.peak.file),
            r.samples,
            r.seconds
        );
    }
    if let Some(learner_rss) = learner_rss {
        println!(
            "| learner-like (this process after part 3: three trainers, replay of {} tuples, plus parts 1–2) | \
            {} | {} | {} | {} | /proc/self/status (RSS right after part 3; the rest now) |",
            base_config().learner.replay_capacity,
            mib(learner_rss),
            mib(me.hwm),
            mib(me.anon),
            mib(me.file)
        );
    }
    println!();
    Ok(())
}
