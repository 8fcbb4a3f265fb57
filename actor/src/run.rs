//! The actor process around [`ActorCore`]: Zenoh in, Zenoh out, metrics, pacing, shutdown.
//!
//! Why it is shaped this way:
//! * Stepping is synchronous on the main thread: one batched libtorch call per step, nothing to
//!   overlap it with on one core. Zenoh delivers weights and control on its own threads through
//!   callbacks that only decode into a "latest only" slot per model; the slot is applied between
//!   two steps, so a step never sees half-loaded weights.
//! * The actor never waits for the learner: before any weights it acts uniformly at random, when
//!   the learner is gone it keeps acting on its last weights (puts to nobody are dropped by Zenoh,
//!   not queued), and the client session reconnects by itself when the learner is back.
//! * Experience goes out with `CongestionControl::Block`: a large batch dropped under pressure is
//!   worse than a short stall (SPEC §8: Drop loses most large messages).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use config::RunConfig;
use node::metrics::{MetricSet, latency_buckets, return_buckets};
use node::net::Join;
use node::shutdown::Stop;
use proto::{
    ActorReport, ControlCommand, Keys, Limits, PerModel, RejectReason, SCHEMA_VERSION, WeightsMessage,
};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::core::ActorCore;
use crate::ledger::Ledger;

/// Options of one actor process beyond the run config.
#[derive(Clone, Debug)]
pub struct ActorOptions {
    pub id: u32,
    /// Actors in the run (for the Ape-X ε schedule).
    pub num_actors: usize,
    pub join: Join,
    /// Its login (or `--insecure`).
    pub security: node::security::Security,
    pub metrics_addr: String,
    /// Stop after this many batched steps (0 = run until stopped).
    pub max_steps: u64,
    /// Where to write the bound metrics address (the launching learner reads it).
    pub metrics_file: Option<std::path::PathBuf>,
    /// The sequence ledger ([`crate::ledger`]); without one a restarted actor starts at 0.
    pub seq_file: Option<std::path::PathBuf>,
}

/// The actor's metrics.
struct ActorMetrics {
    set: MetricSet,
    env_steps: prometheus::IntCounter,
    episodes: prometheus::IntCounter,
    episode_return: prometheus::Histogram,
    sent: prometheus::IntCounter,
    batches: prometheus::IntCounter,
    batch_bytes: prometheus::Histogram,
    inference: prometheus::Histogram,
    shift: prometheus::Histogram,
    version: prometheus::IntGaugeVec,
    applied: prometheus::IntCounterVec,
    rejected: prometheus::IntCounterVec,
    cache: prometheus::IntGaugeVec,
    rss: prometheus::IntGauge,
}

impl ActorMetrics {
    fn new() -> ActorMetrics {
        let set = MetricSet::new("actor");
        let m = ActorMetrics {
            env_steps: set.counter("env_steps_total", "Environment steps taken"),
            episodes: set.counter("episodes_total", "Episodes finished"),
            episode_return: set.histogram("episode_return", "Return of finished episodes", return_buckets()),
            sent: set.counter("experience_sent_total", "Experience tuples sent to the learner"),
            batches: set.counter("batches_sent_total", "Experience batches sent"),
            batch_bytes: set.histogram(
                "batch_bytes",
                "Encoded size of experience batches, bytes",
                prometheus::exponential_buckets(1024.0, 2.0, 16).unwrap(),
            ),
            inference: set.histogram(
                "inference_latency_seconds",
                "Batched inference per step (belief, shift, Q), seconds",
                latency_buckets(),
            ),
            shift: set.histogram(
                "perspective_shift_latency_seconds",
                "Perspective shift (belief provider) per batched step, seconds",
                latency_buckets(),
            ),
            version: set.gauge_vec("weights_version", "Weights version in use", &["model"]),
            applied: set.counter_vec("weights_applied_total", "Weights loaded", &["model"]),
            rejected: set.counter_vec("weights_rejected_total", "Weights messages refused", &["reason"]),
            cache: set.gauge_vec(
                "belief_cache_rows",
                "Perspective-shift cache (actor.belief_cache): rows answered from it (hit) and computed (miss) so far",
                &["kind"],
            ),
            rss: set.gauge("resident_memory_bytes", "Resident set size of this process, bytes"),
            set,
        };
        // every refusal reason is exported from the start (at 0), so that dashboards and alerts
        // see the series before the first refusal
        let reasons = proto::RejectReason::ALL.map(|r| r.label());
        for reason in reasons.iter().chain(&crate::model_set::ApplyError::REASONS) {
            m.rejected.with_label_values(&[reason]).inc_by(0);
        }
        m
    }
}

/// Latest weights per model, written by Zenoh callbacks, taken by the stepping loop.
type Slots = Arc<Mutex<PerModel<Option<WeightsMessage>>>>;

fn offer(slots: &Slots, msg: WeightsMessage) {
    let mut s = slots.lock().unwrap();
    let slot = &mut s[msg.model];
    if slot.as_ref().is_none_or(|old| old.version < msg.version) {
        *slot = Some(msg);
    }
}

/// Runs one actor until SIGINT/SIGTERM, a `ctl` stop, or `max_steps`.
pub fn run(cfg: RunConfig, opts: ActorOptions) -> anyhow::Result<()> {
    tch::set_num_threads(cfg.actor.threads.max(1) as i32);
    let device = models::device::parse(&cfg.actor.device).map_err(|e| anyhow::anyhow!(e))?;
    let metrics = ActorMetrics::new();
    let stop = Stop::new();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
    let metrics_addr = rt.block_on(async {
        stop.on_signals();
        node::metrics::serve(&opts.metrics_addr, metrics.set.clone()).await
    })?;
    tracing::info!(actor = opts.id, metrics = %format!("http://{metrics_addr}/metrics"), "actor starting");
    if let Some(path) = &opts.metrics_file {
        models::fsio::write_atomic(path, metrics_addr.to_string().as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }

    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
    let mut core = ActorCore::new(&cfg, opts.id, opts.num_actors, device).context("building the actor")?;
    let ledger = match &opts.seq_file {
        Some(path) => {
            let (ledger, next) = Ledger::open(path)?;
            if next > 0 {
                tracing::info!(actor = opts.id, next, "continuing the experience sequence of the ledger");
            }
            core.continue_sequence(next);
            Some(ledger)
        }
        None => None,
    };
    let session = node::net::open(&opts.join, &opts.security)?;
    let limits = Limits::default();
    let _token = session
        .liveliness()
        .declare_token(keys.actor_token(opts.id))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;
    let publisher = session
        .declare_publisher(keys.experience(opts.id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the experience publisher: {e}"))?;
    let stats_pub = session
        .declare_publisher(keys.stats(opts.id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the stats publisher: {e}"))?;

    let slots: Slots = Arc::new(Mutex::new(PerModel::default()));
    let bad_weights = Arc::new(AtomicU64::new(0));
    let _weights_sub = {
        let (slots, bad, rejected, run) =
            (slots.clone(), bad_weights.clone(), metrics.rejected.clone(), cfg.run_id.clone());
        session
            .declare_subscriber(keys.weights_all())
            .callback(move |sample| match proto::decode_weights(&sample.payload().to_bytes(), &limits) {
                Ok(msg) if msg.run_id == run => offer(&slots, msg),
                Ok(_) => rejected.with_label_values(&[RejectReason::WrongRun.label()]).inc(),
                Err(e) => {
                    rejected.with_label_values(&[e.reason().label()]).inc();
                    if bad.fetch_add(1, Ordering::Relaxed) == 0 {
                        tracing::warn!("refused a weights message: {e}");
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to weights: {e}"))?
    };
    let paused = Arc::new(AtomicBool::new(false));
    // the learner's rate limiter holds the actors while inserts run ahead of its sampling; a new
    // actor starts held until the learner's first pacing message (sent at its start, on every
    // change and every 2 s): one that started stepping at once would flood a learner that is
    // holding the others (seen in the chaos run: 230 000 random-action tuples in 2 s)
    let held = Arc::new(AtomicBool::new(true));
    let _ctl_sub = {
        let (stop, paused, held, run, me) =
            (stop.clone(), paused.clone(), held.clone(), cfg.run_id.clone(), opts.id);
        // a held actor parks; a release wakes it at once instead of after its nap, so the learner
        // does not idle waiting for experience that a sleeping actor could have been making
        let stepper = std::thread::current();
        session
            .declare_subscriber(keys.ctl_all())
            .callback(move |sample| {
                let target = proto::ctl_target_from_key(sample.key_expr().as_str());
                let for_me = target.is_some_and(|t| t.includes(me));
                match proto::decode_control(&sample.payload().to_bytes(), &limits) {
                    Ok(c) if c.run_id == run && for_me => {
                        match c.command {
                            ControlCommand::Stop => {
                                tracing::info!("ctl stop");
                                stop.set()
                            }
                            ControlCommand::Pause => paused.store(true, Ordering::SeqCst),
                            ControlCommand::Resume => paused.store(false, Ordering::SeqCst),
                            ControlCommand::Hold => held.store(true, Ordering::SeqCst),
                            ControlCommand::Release => held.store(false, Ordering::SeqCst),
                        }
                        stepper.unpark();
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("refused a control message: {e}"),
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to ctl: {e}"))?
    };
    let hello = ActorReport::Hello {
        schema: SCHEMA_VERSION,
        run_id: cfg.run_id.clone(),
        actor_id: opts.id,
        pid: std::process::id(),
        num_envs: cfg.actor.num_envs as u16,
        condition: cfg.condition,
        seed: cfg.seed + opts.id as u64,
    };
    let _ = stats_pub.put(proto::encode(&hello)).wait();

    let period = if cfg.actor.steps_per_second > 0.0 {
        Some(Duration::from_secs_f64(1.0 / cfg.actor.steps_per_second))
    } else {
        None
    };
    let stats_every = Duration::from_secs_f64(cfg.actor.stats_every_s.max(0.1));
    let query_every = Duration::from_secs_f64(cfg.actor.weights_query_every_s.max(0.1));
    let (mut last_stats, mut last_query) = (Instant::now(), None::<Instant>);
    let (mut stats_seq, mut steps, mut steps_at_stats) = (0u64, 0u64, 0u64);
    let mut next_tick = Instant::now();
    while !stop.is_set() && (opts.max_steps == 0 || steps < opts.max_steps) {
        // weights: ask while some model has none; apply whatever arrived
        if !core.models.ready(cfg.condition) && last_query.is_none_or(|t| t.elapsed() >= query_every) {
            query_latest(&session, &keys, &slots, &limits, &cfg.run_id);
            last_query = Some(Instant::now());
        }
        let pending: Vec<WeightsMessage> =
            slots.lock().unwrap().0.iter_mut().filter_map(Option::take).collect();
        for msg in pending {
            match core.models.apply(&msg) {
                Ok(_) => {
                    metrics.applied.with_label_values(&[msg.model.as_str()]).inc();
                    metrics.version.with_label_values(&[msg.model.as_str()]).set(msg.version as i64);
                    tracing::debug!(model = %msg.model, version = msg.version, "weights applied");
                }
                Err(e) => {
                    metrics.rejected.with_label_values(&[e.reason()]).inc();
                    tracing::warn!("weights not applied: {e}");
                }
            }
        }
        if paused.load(Ordering::SeqCst) || held.load(Ordering::SeqCst) {
            std::thread::park_timeout(Duration::from_millis(50)); // a control message unparks it
            continue;
        }
        let out = core.step()?;
        if !out.stepped {
            // frozen protocol: no beliefs without the frozen models; the query above asks again
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        steps += 1;
        metrics.env_steps.inc_by(cfg.actor.num_envs as u64);
        if let Some(t) = out.timing {
            metrics.inference.observe(t.inference.as_secs_f64());
            metrics.shift.observe(t.shift.as_secs_f64());
        }
        if let Some(batch) = out.batch {
            // the encoded buffer moves into the put (no copy); Block: never drop experience
            let bytes = proto::encode(&batch);
            metrics.batch_bytes.observe(bytes.len() as f64);
            if let Some(ledger) = &ledger {
                ledger.record(batch.seq)?;
            }
            match publisher.put(bytes).wait() {
                Ok(()) => {
                    metrics.batches.inc();
                    metrics.sent.inc_by((batch.num_envs as u64) * batch.steps as u64);
                }
                Err(e) => tracing::warn!("sending an experience batch: {e}"),
            }
        }
        if last_stats.elapsed() >= stats_every {
            let finished = core.take_finished();
            for f in &finished {
                metrics.episodes.inc();
                metrics.episode_return.observe(f.episode_return as f64);
            }
            let secs = last_stats.elapsed().as_secs_f64();
            let report = ActorReport::Stats {
                schema: SCHEMA_VERSION,
                run_id: cfg.run_id.clone(),
                actor_id: opts.id,
                seq: stats_seq,
                env_steps: core.env_steps,
                episodes: core.episodes,
                weights: core.versions(),
                steps_per_second: ((steps - steps_at_stats) as f64 * cfg.actor.num_envs as f64 / secs) as f32,
                finished,
            };
            let _ = stats_pub.put(proto::encode(&report)).wait();
            metrics.rss.set(node::metrics::rss_bytes() as i64);
            if let Some(c) = core.cache_stats() {
                metrics.cache.with_label_values(&["hit"]).set(c.hits as i64);
                metrics.cache.with_label_values(&["miss"]).set(c.misses as i64);
            }
            stats_seq += 1;
            steps_at_stats = steps;
            last_stats = Instant::now();
        }
        if let Some(p) = period {
            next_tick += p;
            let now = Instant::now();
            if next_tick > now {
                std::thread::sleep(next_tick - now);
            } else if now - next_tick > p * 4 {
                next_tick = now; // fell far behind: do not try to catch up in a burst
            }
        }
    }
    let hit_rate = core.cache_stats().map(|c| c.hit_rate());
    tracing::info!(
        actor = opts.id,
        env_steps = core.env_steps,
        episodes = core.episodes,
        belief_cache_hit_rate = ?hit_rate,
        "actor stopped"
    );
    drop(_token);
    let _ = session.close().wait();
    Ok(())
}

/// Asks the learner's queryable for the latest weights of every model (bounded wait).
fn query_latest(session: &zenoh::Session, keys: &Keys, slots: &Slots, limits: &Limits, run: &str) {
    let Ok(replies) = session.get(keys.weights_latest_all()).timeout(Duration::from_secs(2)).wait() else {
        return;
    };
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            match proto::decode_weights(&sample.payload().to_bytes(), limits) {
                Ok(msg) if msg.run_id == run => offer(slots, msg),
                Ok(_) => {}
                Err(e) => tracing::warn!("refused a latest-weights reply: {e}"),
            }
        }
    }
}
