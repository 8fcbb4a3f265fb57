//! Part 1, transport: actor → learner experience against raw Zenoh over TCP loopback in this
//! process (RAW, WIRE, OURS in alternating rounds), and the CPU cost of one message without
//! transport (see the [module doc](super)).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use config::Protocol;
use learner::core::Learner;
use learner::replay::Replay;
use node::net::Join;
use node::security::{Credentials, Security};
use proto::{ExperienceBatch, Keys};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use tch::Device;
use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::process::cpu_time;
use super::report::{Report, say};
use super::{ACTOR_ID, Bench, free_port, range, real_batches};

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
/// Untimed messages before each timed transfer.
const WARMUP_MESSAGES: u64 = 64;
/// Distinct real batches per shape the publisher cycles through.
const DISTINCT_BATCHES: usize = 8;
/// The actor id every benchmark batch carries.
const MB: f64 = 1e6;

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

/// Part 1: the transport table and the per-message CPU cost table, on `bench.secs` per batch shape;
/// `insecure`: sessions without logins or access control; `empty_replay`: OURS's learner starts
/// with an empty replay instead of a full, cycling one.
pub fn run(rep: &mut Report, bench: &Bench, insecure: bool, empty_replay: bool) -> anyhow::Result<()> {
    let secs = bench.secs;
    let joint = bench.config(Protocol::Joint);
    let keys = Keys::new(&joint.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    let how = if insecure { "without logins or access control (--insecure-transport)" } else { "secured" };
    eprintln!("[mbbench] 1. transport: opening two Zenoh sessions over TCP loopback, {how}");
    let link = Link::open(&keys, insecure)?;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut rows = Vec::new();
    let mut costs = Vec::new();
    for (protocol, e, t) in SHAPES {
        let cfg = bench.config(protocol);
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
        | owned decode + validate (before) | replay insert | `Learner::accept` (all) | accept ceiling (messages/s) \
        | `accept` with the replay log | of which the log | replay log on disk after a checkpoint (MB) |"
    );
    say!(rep, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (protocol, e, t, len, c) in &costs {
        let us = |x: f64| format!("{:.1} µs", x * 1e6);
        say!(
            rep,
            "| {} | {e}×{t} | {len} | {} | {} | {} | {} | {} | {} | {:.0} | {} | {} | {:.0} |",
            protocol.as_str(),
            us(c.encode),
            us(c.parse),
            us(c.validate),
            us(c.decode),
            us(c.insert),
            us(c.accept),
            1.0 / c.accept,
            us(c.accept_logged),
            us(c.accept_logged - c.accept),
            c.log_bytes as f64 / 1e6
        );
        rep.record(json!({
            "part": "codec", "protocol": protocol.as_str(), "batch": format!("{e}x{t}"),
            "bytes_per_message": len, "encode_us": c.encode * 1e6, "parse_us": c.parse * 1e6,
            "decode_us": c.decode * 1e6,
            "validate_us": c.validate * 1e6, "insert_us": c.insert * 1e6, "accept_us": c.accept * 1e6,
            "accept_per_s": 1.0 / c.accept, "accept_logged_us": c.accept_logged * 1e6,
            "replay_log_bytes": c.log_bytes,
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
    /// `Learner::accept` with the replay log: the above and the append.
    accept_logged: f64,
    /// The replay log on disk at the end, its ring full, after a checkpoint.
    log_bytes: u64,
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

/// The next batch of the sequence, untimed, to every learner of `learners`.
fn feed_both(
    batches: &mut [ExperienceBatch],
    seq: &mut u64,
    buf: &mut Vec<u8>,
    learners: [&mut Learner; 2],
) -> anyhow::Result<()> {
    let b = &mut batches[*seq as usize % DISTINCT_BATCHES];
    b.seq = *seq;
    *seq += 1;
    proto::encode_into(b, buf);
    for l in learners {
        l.accept(buf, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected untimed: {why}"))?;
    }
    Ok(())
}

/// Times each stage for about `secs` on `batches`, one message at a time.
fn codec_cost(
    learner: &mut Learner,
    mut batches: Vec<ExperienceBatch>,
    secs: f64,
    seq: &mut u64,
) -> anyhow::Result<Costs> {
    let (cfg, limits) = (learner.cfg.clone(), proto::Limits::default());
    let (vs, h, d) = (cfg.task.view_size, cfg.task.horizon, cfg.belief_dim());
    let mut replay = Replay::new(cfg.learner.replay_capacity, vs, h, d);
    fill(&mut replay, &batches[0]);
    // the same learner with its replay log (`learner::replay_log`) in a scratch folder, its ring
    // filled through `accept` so that the log is a ring's worth and retires segments as it cycles;
    // `learner` takes the same batches, so that neither sees a gap in the sequence
    let scratch = tempfile::tempdir()?;
    let mut logged = Learner::new(&cfg, Device::Cpu)?;
    logged.open_replay_log(scratch.path())?;
    let mut buf = Vec::new();
    while logged.replay.inserted < 2 * logged.replay.capacity() as u64 {
        feed_both(&mut batches, seq, &mut buf, [&mut *learner, &mut logged])?;
    }
    let (mut sum, mut n) = (Costs::default(), 0u32);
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
        // the two learners in turn, first one then the other, so that neither always finds the
        // batch in the cache
        for k in 0..2 {
            let t = Instant::now();
            if (k + n) % 2 == 0 {
                learner.accept(&buf, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected: {why}"))?;
                time(&mut sum.accept, t);
            } else {
                logged.accept(&buf, Some(ACTOR_ID)).map_err(|why| anyhow!("rejected (logged): {why}"))?;
                time(&mut sum.accept_logged, t);
            }
        }
        n += 1;
    }
    // a checkpoint moves the log's mark past its records; the next batch retires the segments
    // whose rows the ring overwrote: what stays on disk is the steady state, about one ring
    logged.checkpoint(scratch.path(), 0.0)?;
    feed_both(&mut batches, seq, &mut buf, [&mut *learner, &mut logged])?;
    let written = logged.metrics.replay_log.with_label_values(&["written"]).get();
    if written != logged.counters.batches {
        bail!("the replay log wrote {written} records for {} batches", logged.counters.batches);
    }
    let n = n as f64;
    Ok(Costs {
        encode: sum.encode / n,
        parse: sum.parse / n,
        decode: sum.decode / n,
        validate: sum.validate / n,
        insert: sum.insert / n,
        accept: sum.accept / n,
        accept_logged: sum.accept_logged / n,
        log_bytes: logged.metrics.replay_log_bytes.get() as u64,
    })
}
