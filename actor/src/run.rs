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
//! * Nothing it sends is lost with a learner: every batch stays in the outbox ([`crate::outbox`])
//!   until the learner acknowledges it as durable, and goes again to a learner that lacks it
//!   (`deliver`, between two steps, also while held).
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
    Ack, ActorReport, ControlCommand, Keys, Limits, PerModel, RejectReason, SCHEMA_VERSION, WeightsMessage,
};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::core::ActorCore;
use crate::ledger::Ledger;
use crate::outbox::Outbox;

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
    /// The sequence ledger ([`crate::ledger`]); without one a restarted actor starts at 0. The
    /// outbox ([`crate::outbox`]) lives beside it, in `<ledger>.outbox/`; without a ledger, in
    /// memory only.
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
    resent: prometheus::IntCounter,
    dropped: prometheus::IntCounter,
    outbox: prometheus::IntGaugeVec,
    outbox_errors: prometheus::IntCounter,
    batch_bytes: prometheus::Histogram,
    inference: prometheus::Histogram,
    shift: prometheus::Histogram,
    version: prometheus::IntGaugeVec,
    applied: prometheus::IntCounterVec,
    rejected: prometheus::IntCounterVec,
    cache: prometheus::IntGaugeVec,
}

impl ActorMetrics {
    fn new() -> ActorMetrics {
        let set = MetricSet::new("actor");
        let m = ActorMetrics {
            env_steps: set.counter("env_steps_total", "Environment steps taken"),
            episodes: set.counter("episodes_total", "Episodes finished"),
            episode_return: set.histogram("episode_return", "Return of finished episodes", return_buckets()),
            sent: set.counter("experience_sent_total", "Experience tuples sent to the learner"),
            batches: set.counter("batches_sent_total", "Experience batches sent (each once: re-sends are counted apart)"),
            resent: set.counter(
                "batches_resent_total",
                "Experience batches sent again because the learner had not acknowledged them",
            ),
            dropped: set.counter(
                "batches_dropped_total",
                "Experience batches dropped unacknowledged because the outbox was full (actor.outbox_mib)",
            ),
            outbox: set.gauge_vec(
                "outbox",
                "Batches (unit=batches) and bytes (unit=bytes) sent and not yet acknowledged",
                &["unit"],
            ),
            outbox_errors: set.counter(
                "outbox_disk_errors_total",
                "Outbox files that could not be written or removed (the batch stays in memory)",
            ),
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

/// The latest acknowledgement, written by the Zenoh callback, taken by the stepping loop.
type AckSlot = Arc<Mutex<Option<Ack>>>;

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
        fsio::write_atomic(path, metrics_addr.to_string().as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let mut core = ActorCore::new(&cfg, opts.id, opts.num_actors, device).context("building the actor")?;
    let (ledger, outbox) = open_ledger(&mut core, &cfg, &opts)?;
    let wires = Wires::open(&cfg, &opts, &metrics, &stop)?;
    wires.hello(&cfg, opts.id, core.next_seq());
    let mut stepper =
        Stepper { cfg: &cfg, opts: &opts, core, metrics, ledger, outbox, learner: None, wires, stats_seq: 0 };
    stepper.run(&stop)?;
    let Stepper { core, wires, .. } = stepper;
    let hit_rate = core.cache_stats().map(|c| c.hit_rate());
    tracing::info!(
        actor = opts.id,
        env_steps = core.env_steps,
        episodes = core.episodes,
        belief_cache_hit_rate = ?hit_rate,
        "actor stopped"
    );
    wires.close();
    Ok(())
}

/// The sequence ledger of `--seq-file`, if given (the core continues the sequence it holds), and
/// the outbox, beside the ledger or in memory only.
fn open_ledger(
    core: &mut ActorCore,
    cfg: &RunConfig,
    opts: &ActorOptions,
) -> anyhow::Result<(Option<Ledger>, Outbox)> {
    let max_bytes = cfg.actor.outbox_mib << 20;
    let Some(path) = &opts.seq_file else {
        return Ok((None, Outbox::open(None, max_bytes, opts.id, 0)?.0));
    };
    let (ledger, next) = Ledger::open(path)?;
    if next > 0 {
        tracing::info!(actor = opts.id, next, "continuing the experience sequence of the ledger");
    }
    core.continue_sequence(next);
    let (outbox, loaded) = Outbox::open(Some(&path.with_extension("outbox")), max_bytes, opts.id, next)?;
    if loaded.batches > 0 || loaded.discarded > 0 {
        tracing::info!(
            actor = opts.id,
            batches = loaded.batches,
            discarded = loaded.discarded,
            from = outbox.floor(),
            "unacknowledged batches of the last run kept for sending again"
        );
    }
    Ok((Some(ledger), outbox))
}

/// The actor's Zenoh side: its token, publishers, and the weights and control subscribers, whose
/// callbacks only fill the latest-weights slots and set the flags the stepping loop reads.
struct Wires {
    session: zenoh::Session,
    keys: Keys,
    limits: Limits,
    token: zenoh::liveliness::LivelinessToken,
    experience: zenoh::pubsub::Publisher<'static>,
    stats: zenoh::pubsub::Publisher<'static>,
    slots: Slots,
    ack: AckSlot,
    _weights_sub: zenoh::pubsub::Subscriber<()>,
    _ack_sub: zenoh::pubsub::Subscriber<()>,
    _ctl_sub: zenoh::pubsub::Subscriber<()>,
    /// A user's `Pause` (until `Resume`).
    paused: Arc<AtomicBool>,
    /// The learner's rate limiter: inserts ran ahead, stop stepping until `Release`.
    held: Arc<AtomicBool>,
}

impl Wires {
    fn open(
        cfg: &RunConfig,
        opts: &ActorOptions,
        metrics: &ActorMetrics,
        stop: &Stop,
    ) -> anyhow::Result<Wires> {
        let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
        let session = node::net::open(&opts.join, &opts.security)?;
        let limits = Limits::default();
        let token = session
            .liveliness()
            .declare_token(keys.actor_token(opts.id))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;
        let experience = session
            .declare_publisher(keys.experience(opts.id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the experience publisher: {e}"))?;
        let stats = session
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
        let ack: AckSlot = Arc::new(Mutex::new(None));
        let _ack_sub = {
            let (slot, run, me) = (ack.clone(), cfg.run_id.clone(), opts.id);
            session
                .declare_subscriber(keys.ack(opts.id))
                .callback(move |sample| match proto::decode_ack(&sample.payload().to_bytes(), &limits) {
                    Ok(a) if a.run_id == run && a.actor_id == me => *slot.lock().unwrap() = Some(a),
                    Ok(_) => {}
                    Err(e) => tracing::warn!("refused an acknowledgement: {e}"),
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to acknowledgements: {e}"))?
        };
        let paused = Arc::new(AtomicBool::new(false));
        // the learner's rate limiter holds the actors while inserts run ahead of its sampling; a
        // new actor starts held until the learner's first pacing message (sent at its start, on
        // every change and every 2 s): one that started stepping at once would flood a learner
        // that is holding the others (seen in the chaos run: 230 000 random-action tuples in 2 s)
        let held = Arc::new(AtomicBool::new(true));
        let _ctl_sub = {
            let (stop, paused, held, run, me) =
                (stop.clone(), paused.clone(), held.clone(), cfg.run_id.clone(), opts.id);
            // a held actor parks; a release wakes it at once instead of after its nap, so the
            // learner does not idle waiting for experience that a sleeping actor could have made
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
        Ok(Wires {
            session,
            keys,
            limits,
            token,
            experience,
            stats,
            slots,
            ack,
            _weights_sub,
            _ack_sub,
            _ctl_sub,
            paused,
            held,
        })
    }

    /// Says hello on `stats/<actor>`: who this actor is and how it acts.
    fn hello(&self, cfg: &RunConfig, id: u32, next_seq: u64) {
        let hello = ActorReport::Hello {
            schema: SCHEMA_VERSION,
            run_id: cfg.run_id.clone(),
            actor_id: id,
            pid: std::process::id(),
            num_envs: cfg.actor.num_envs as u16,
            condition: cfg.condition,
            seed: config::actor_seed(cfg.seed, id),
            next_seq,
        };
        let _ = self.stats.put(proto::encode(&hello)).wait();
    }

    /// Whether a user's pause or the learner's rate limiter holds this actor.
    fn waiting(&self) -> bool {
        self.paused.load(Ordering::SeqCst) || self.held.load(Ordering::SeqCst)
    }

    /// Withdraws the liveliness token, then closes the session.
    fn close(self) {
        drop(self.token);
        let _ = self.session.close().wait();
    }
}

/// The stepping loop and what it keeps between steps.
struct Stepper<'a> {
    cfg: &'a RunConfig,
    opts: &'a ActorOptions,
    core: ActorCore,
    metrics: ActorMetrics,
    ledger: Option<Ledger>,
    outbox: Outbox,
    /// The learner process whose acknowledgement came last (`Ack::learner`).
    learner: Option<u64>,
    wires: Wires,
    stats_seq: u64,
}

impl Stepper<'_> {
    /// Steps until stopped or `max_steps`: weights between two steps, a batch every k steps, a
    /// report every `stats_every_s`, paced at `steps_per_second` when set.
    fn run(&mut self, stop: &Stop) -> anyhow::Result<()> {
        let a = &self.cfg.actor;
        let period = (a.steps_per_second > 0.0).then(|| Duration::from_secs_f64(1.0 / a.steps_per_second));
        let stats_every = Duration::from_secs_f64(a.stats_every_s.max(0.1));
        let query_every = Duration::from_secs_f64(a.weights_query_every_s.max(0.1));
        let (mut last_stats, mut last_query) = (Instant::now(), None::<Instant>);
        let (mut steps, mut steps_at_stats) = (0u64, 0u64);
        let mut next_tick = Instant::now();
        while !stop.is_set() && (self.opts.max_steps == 0 || steps < self.opts.max_steps) {
            // weights: ask while some model has none; apply whatever arrived
            if !self.core.models.ready(self.cfg.condition)
                && last_query.is_none_or(|t| t.elapsed() >= query_every)
            {
                let w = &self.wires;
                query_latest(&w.session, &w.keys, &w.slots, &w.limits, &self.cfg.run_id);
                last_query = Some(Instant::now());
            }
            self.apply_weights();
            self.deliver();
            if self.wires.waiting() {
                std::thread::park_timeout(Duration::from_millis(50)); // a control message unparks it
                continue;
            }
            let out = self.core.step()?;
            if !out.stepped {
                // frozen protocol: no beliefs without the frozen models; the query above asks again
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            steps += 1;
            self.metrics.env_steps.inc_by(a.num_envs as u64);
            if let Some(t) = out.timing {
                self.metrics.inference.observe(t.inference.as_secs_f64());
                self.metrics.shift.observe(t.shift.as_secs_f64());
            }
            if let Some(batch) = out.batch {
                self.send(&batch)?;
            }
            if last_stats.elapsed() >= stats_every {
                let per_s =
                    (steps - steps_at_stats) as f64 * a.num_envs as f64 / last_stats.elapsed().as_secs_f64();
                self.report(per_s as f32);
                (steps_at_stats, last_stats) = (steps, Instant::now());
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
        Ok(())
    }

    /// Applies the weights that arrived since the last step.
    fn apply_weights(&mut self) {
        let pending: Vec<WeightsMessage> =
            self.wires.slots.lock().unwrap().0.iter_mut().filter_map(Option::take).collect();
        for msg in pending {
            match self.core.models.apply(&msg) {
                Ok(_) => {
                    self.metrics.applied.with_label_values(&[msg.model.as_str()]).inc();
                    self.metrics.version.with_label_values(&[msg.model.as_str()]).set(msg.version as i64);
                    tracing::debug!(model = %msg.model, version = msg.version, "weights applied");
                }
                Err(e) => {
                    self.metrics.rejected.with_label_values(&[e.reason()]).inc();
                    tracing::warn!("weights not applied: {e}");
                }
            }
        }
    }

    /// Sends one experience batch: into the outbox (until acknowledged), its sequence into the
    /// ledger, then the put. Block: never drop experience.
    fn send(&mut self, batch: &proto::ExperienceBatch) -> anyhow::Result<()> {
        let bytes = proto::encode(batch);
        self.metrics.batch_bytes.observe(bytes.len() as f64);
        // the outbox before the ledger: a kill between the two leaves a file the restarted actor
        // discards (its ledger does not name it; it makes a new batch under that number), never a
        // batch the ledger names that nobody holds
        let dropped = self.outbox.push(batch.seq, &bytes, Instant::now());
        if let Some(ledger) = &self.ledger {
            ledger.record(batch.seq)?;
        }
        if dropped > 0 {
            self.metrics.dropped.inc_by(dropped);
            if self.metrics.dropped.get() == dropped {
                tracing::warn!(
                    bound_mib = self.cfg.actor.outbox_mib,
                    "the outbox is full: dropping its oldest unacknowledged batches (counted)"
                );
            }
        }
        self.export_outbox();
        match self.wires.experience.put(bytes).wait() {
            Ok(()) => {
                self.metrics.batches.inc();
                self.metrics.sent.inc_by((batch.num_envs as u64) * batch.steps as u64);
            }
            Err(e) => tracing::warn!("sending an experience batch: {e}"),
        }
        Ok(())
    }

    /// Takes in the learner's latest acknowledgement: forgets what it holds, and sends again what
    /// it lacks: at once to a learner heard from for the first time (it may have just come back
    /// from a crash), else what has waited `actor.resend_after_s` unacknowledged.
    fn deliver(&mut self) {
        let Some(ack) = self.wires.ack.lock().unwrap().take() else { return };
        self.outbox.acknowledge(ack.next);
        let new_learner = self.learner != Some(ack.learner);
        if new_learner && self.learner.is_some() {
            tracing::info!(from = ack.next, held = self.outbox.len(), "a new learner: sending what it lacks");
        }
        self.learner = Some(ack.learner);
        let after = Duration::from_secs_f64(self.cfg.actor.resend_after_s);
        // a batch sent within the last second may still be on its way to the new learner
        let after = if new_learner { after.min(Duration::from_secs(1)) } else { after };
        for (_, bytes) in self.outbox.due(ack.next, after, Instant::now()) {
            match self.wires.experience.put(bytes).wait() {
                Ok(()) => self.metrics.resent.inc(),
                Err(e) => tracing::warn!("sending an experience batch again: {e}"),
            }
        }
        self.export_outbox();
    }

    fn export_outbox(&self) {
        let m = &self.metrics;
        m.outbox.with_label_values(&["batches"]).set(self.outbox.len() as i64);
        m.outbox.with_label_values(&["bytes"]).set(self.outbox.bytes() as i64);
        m.outbox_errors.inc_by(self.outbox.disk_errors.saturating_sub(m.outbox_errors.get()));
    }

    /// Reports the episodes finished since the last report, the counters and the throughput.
    fn report(&mut self, steps_per_second: f32) {
        let finished = self.core.take_finished();
        for f in &finished {
            self.metrics.episodes.inc();
            self.metrics.episode_return.observe(f.episode_return as f64);
        }
        let report = ActorReport::Stats {
            schema: SCHEMA_VERSION,
            run_id: self.cfg.run_id.clone(),
            actor_id: self.opts.id,
            seq: self.stats_seq,
            env_steps: self.core.env_steps,
            episodes: self.core.episodes,
            weights: self.core.versions(),
            steps_per_second,
            finished,
            resend_from: self.outbox.floor(),
        };
        let _ = self.wires.stats.put(proto::encode(&report)).wait();
        if let Some(c) = self.core.cache_stats() {
            self.metrics.cache.with_label_values(&["hit"]).set(c.hits as i64);
            self.metrics.cache.with_label_values(&["miss"]).set(c.misses as i64);
        }
        self.stats_seq += 1;
    }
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
