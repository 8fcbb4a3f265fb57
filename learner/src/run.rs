//! The learner process: Zenoh in (experience, stats, liveliness), Zenoh out (weights broadcast and
//! the latest-weights queryable), the training loop, the run directory, local actors.
//!
//! The loop is single-threaded on purpose: libtorch updates are the bottleneck and run on this
//! thread; between two updates it drains the bounded subscriber queues (experience first), so
//! back-pressure is explicit: when the learner falls behind, the queue fills and Zenoh blocks the
//! publishers (their puts use `CongestionControl::Block`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use config::RunConfig;
use node::net::Join;
use node::shutdown::Stop;
use proto::{ActorReport, Control, ControlCommand, CtlTarget, Keys, Limits, ModelId, PerModel};
use strum::VariantArray;
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

use crate::checkpoint;
use crate::core::{Housekeeping, Learner};
use crate::launch::Launcher;
use crate::records::Records;

/// Options beyond the run config.
#[derive(Clone, Debug)]
pub struct LearnerOptions {
    pub run_dir: PathBuf,
    /// Local actor processes to start and supervise.
    pub actors: usize,
    pub join: Join,
    pub metrics_addr: String,
    /// Ignore existing checkpoints.
    pub fresh: bool,
    /// Extra arguments for local actors (e.g. `--log-json`).
    pub actor_args: Vec<String>,
    /// Local actor i serves metrics on 127.0.0.1:(base + i); 0 = any free port.
    pub actor_metrics_port_base: u16,
    /// `--insecure`: no logins, no access control (SPEC §6 makes this an explicit choice).
    pub insecure: bool,
    /// `--credentials FILE`: the run's logins in a cluster (the embedded learner makes its own).
    pub credentials: Option<PathBuf>,
}

/// The learner's session security and the flags that give its local actors theirs.
fn security(
    cfg: &RunConfig,
    opts: &LearnerOptions,
    keys: &Keys,
) -> anyhow::Result<(node::security::Security, Vec<String>)> {
    use node::security::{self, Credentials, Security};
    if opts.insecure {
        return Ok((Security::Insecure, vec!["--insecure".into()]));
    }
    match &opts.join {
        Join::Listen(_) => {
            // the embedded default: this run's own logins, and the access-control list enforced here
            let actors = cfg.net.max_actors.max(opts.actors as u32);
            let creds = Credentials::load_or_create(&opts.run_dir, &cfg.run_id, actors)?;
            let dictionary = creds.write_dictionary(&opts.run_dir)?;
            let acl = security::acl(keys, creds.actors.len() as u32);
            let file = opts.run_dir.join(security::CREDENTIALS_FILE);
            Ok((
                Security::Guard { dictionary, acl },
                vec!["--credentials".into(), file.display().to_string()],
            ))
        }
        join => {
            let s = security::client(
                false,
                opts.credentials.as_deref(),
                &cfg.run_id,
                security::Role::Learner,
                join.is_file(),
            )?;
            let flags = match &opts.credentials {
                Some(file) => vec!["--credentials".into(), file.display().to_string()],
                None => vec![],
            };
            Ok((s, flags))
        }
    }
}

/// Writes the config (with the git revision) into the run directory; returns its path.
pub fn write_config(cfg: &RunConfig, run_dir: &std::path::Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(run_dir)
        .with_context(|| format!("creating the run directory {}", run_dir.display()))?;
    let path = run_dir.join("config.toml");
    let text = format!(
        "# mindbridge run config, git revision {}\n# every key is documented in config/src/run.rs and config/src/models.rs\n{}",
        node::GIT_REVISION,
        cfg.to_toml()
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Logs what the schedule did (`what` names the evaluation).
fn log_housekeeping(done: &Housekeeping, what: &str) {
    if let Some(r) = &done.evaluation {
        tracing::info!(mean = r.mean_return, median = r.median_return, escort = r.escort_rate, "{what}");
    }
    if let Some(dir) = &done.checkpoint {
        tracing::info!(checkpoint = %dir.display(), "checkpoint written");
    }
}

/// Runs the learner until the budget is spent or a signal arrives.
pub fn run(cfg: RunConfig, opts: LearnerOptions) -> anyhow::Result<()> {
    let started = Instant::now();
    tch::set_num_threads(cfg.learner.threads.max(1) as i32);
    let device = models::device::parse(&cfg.learner.device).map_err(|e| anyhow::anyhow!(e))?;
    let run_dir = opts.run_dir.clone();
    let config_path = write_config(&cfg, &run_dir)?;
    let mut learner = Learner::new(&cfg, device)?;
    learner.prepare_models(&run_dir)?;
    let phase1_s = started.elapsed().as_secs_f64();
    let wall_before = resume_or_start(&mut learner, &run_dir, opts.fresh)?;
    let mut records = Records::open(&run_dir, &format!("{} - condition {}", cfg.run_id, cfg.condition))?;

    let stop = Stop::new();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
    let metrics_addr = rt.block_on(async {
        stop.on_signals();
        node::metrics::serve(&opts.metrics_addr, learner.metrics.set.clone()).await
    })?;
    let endpoints = run_dir.join("endpoints");
    std::fs::create_dir_all(&endpoints)?;
    std::fs::write(endpoints.join("learner"), metrics_addr.to_string())?;
    node::status::append(&run_dir, node::status::Event::Started { metrics: metrics_addr.to_string() });

    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
    let (security, actor_security) = security(&cfg, &opts, &keys)?;
    let wires = Wires::open(&cfg, &keys, node::net::open(&opts.join, &security)?)?;
    // weights exist from the start (a resumed run continues its versions), so actors never wait a
    // whole broadcast period
    wires.broadcast(&mut learner)?;
    let mut launcher = start_actors(&cfg, &opts, &config_path, actor_security)?;
    eprintln!(
        "mindbridge learner: run directory {}\n  learner metrics http://{metrics_addr}/metrics\n  actor metrics addresses appear in {}/",
        run_dir.display(),
        endpoints.display()
    );

    let t0 = Instant::now();
    let mut train = Training::new(&learner, &run_dir, wall_before, started);
    let reason = train.run(&mut learner, &mut records, &wires, launcher.as_mut(), &stop)?;
    tracing::info!(reason, "learner stopping");
    // the local actors stop first and their last batches are taken in, so that the final
    // checkpoint counts everything they sent (sent = received + dropped + lost + missing, exactly)
    if let Some(launcher) = launcher.take() {
        wires.drain_stopping(launcher, &mut learner);
    }
    let loop_s = t0.elapsed().as_secs_f64();
    let done = learner.finish(&mut records, &run_dir, train.wall())?;
    log_housekeeping(&done, "final greedy evaluation");
    train.clock.lap(Stage::Finish);
    train.clock.export(&learner.metrics.loop_seconds);
    let seconds = Seconds { started, phase1: phase1_s, loop_s };
    write_summary(&run_dir, &RunSummary::new(reason, &learner, records.episodes(), seconds, &train.clock))?;
    node::status::append(&run_dir, node::status::Event::Stopped { reason: reason.to_string() });
    let dir = done.checkpoint.expect("finish always writes a checkpoint");
    let _ = wires.session.close().wait();
    eprintln!(
        "mindbridge learner stopped ({reason}) after {:.0} s (phase 1 {:.0} s): {} env steps, {} episodes, median return of the last 100 {:.2}, version {}\n  checkpoint {}\n  curve {}",
        started.elapsed().as_secs_f64(),
        phase1_s,
        learner.counters.env_steps,
        records.episodes(),
        records.median_recent(),
        learner.counters.version,
        dir.display(),
        run_dir.join("returns.png").display()
    );
    Ok(())
}

/// Resumes from the run directory's latest checkpoint and its replay log (unless `fresh`);
/// returns the wall seconds the run had spent before. A learner killed before its first
/// checkpoint resumes from its replay log alone. A new run clears the local actors' sequence
/// ledgers and outboxes and the replay log, so that sequences start again with its counters.
fn resume_or_start(learner: &mut Learner, run_dir: &Path, fresh: bool) -> anyhow::Result<f64> {
    let log_dir = run_dir.join(crate::replay_log::DIR);
    let checkpoint = checkpoint::latest(run_dir).filter(|_| !fresh);
    let log_left = !fresh
        && learner.cfg.learner.replay_log
        && std::fs::read_dir(&log_dir).is_ok_and(|mut d| d.next().is_some());
    if checkpoint.is_none() && !log_left {
        for dir in [run_dir.join(crate::launch::LEDGERS), log_dir] {
            if dir.exists() {
                std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
            }
        }
        learner.open_replay_log(run_dir)?;
        return Ok(0.0);
    }
    let wall_before = match &checkpoint {
        Some(dir) => learner.resume(dir)?,
        None => 0.0,
    };
    let t0 = Instant::now();
    let load = learner.open_replay_log(run_dir)?;
    let c = &learner.counters;
    tracing::info!(
        checkpoint = %checkpoint.as_deref().map_or("none".into(), |d| d.display().to_string()),
        version = c.version,
        env_steps = c.env_steps,
        replay = learner.replay.len(),
        log_records = load.records,
        after_checkpoint = load.after_checkpoint,
        corrupt = load.corrupt,
        load_seconds = t0.elapsed().as_secs_f64(),
        "resumed"
    );
    let name = checkpoint.as_deref().and_then(Path::file_name).unwrap_or_default();
    node::status::append(
        run_dir,
        node::status::Event::Resumed {
            checkpoint: name.to_string_lossy().into_owned(),
            env_steps: c.env_steps,
            replay: learner.replay.len() as u64,
        },
    );
    Ok(wall_before)
}

/// Starts the `--actors N` local actors (none without it), connected to this learner's listener.
fn start_actors(
    cfg: &RunConfig,
    opts: &LearnerOptions,
    config_path: &Path,
    actor_security: Vec<String>,
) -> anyhow::Result<Option<Launcher>> {
    if opts.actors == 0 {
        return Ok(None);
    }
    let mut actor_args = opts.actor_args.clone();
    actor_args.extend(actor_security);
    let connect = match &opts.join {
        Join::Listen(eps) => eps.first().cloned().unwrap_or_else(|| cfg.net.listen.clone()),
        _ => cfg.net.listen.clone(),
    };
    Ok(Some(Launcher::start(
        opts.actors,
        config_path,
        &connect,
        &opts.run_dir,
        cfg.learner.max_actor_restarts,
        opts.actor_metrics_port_base,
        &actor_args,
    )?))
}

type Fifo<T> = zenoh::handlers::FifoChannelHandler<T>;

/// The learner's Zenoh side: what it subscribes to, publishes and answers.
struct Wires {
    session: zenoh::Session,
    keys: Keys,
    run_id: String,
    experience: zenoh::pubsub::Subscriber<Fifo<Sample>>,
    stats: zenoh::pubsub::Subscriber<Fifo<Sample>>,
    alive: zenoh::pubsub::Subscriber<Fifo<Sample>>,
    weights: PerModel<zenoh::pubsub::Publisher<'static>>,
    ctl: zenoh::pubsub::Publisher<'static>,
    /// The latest encoded weights message per model, served to new actors by `_queryable`.
    latest: Arc<Mutex<PerModel<Option<Vec<u8>>>>>,
    _queryable: zenoh::query::Queryable<()>,
    /// This process's random id in its acknowledgements (`Ack::learner`).
    boot: u64,
}

impl Wires {
    /// Declares every subscriber, publisher and the latest-weights queryable on `session`.
    fn open(cfg: &RunConfig, keys: &Keys, session: zenoh::Session) -> anyhow::Result<Wires> {
        let experience = session
            .declare_subscriber(keys.experience_all())
            .with(FifoChannel::new(cfg.learner.queue))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to experience: {e}"))?;
        let stats = session
            .declare_subscriber(keys.stats_all())
            .with(FifoChannel::new(1024))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to stats: {e}"))?;
        let alive = session
            .liveliness()
            .declare_subscriber(keys.actors_all())
            .history(true)
            .with(FifoChannel::new(1024))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to actor liveliness: {e}"))?;
        let mut weights = Vec::new();
        for model in ModelId::ALL {
            weights.push(
                session
                    .declare_publisher(keys.weights(model))
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("declaring the {model} weights publisher: {e}"))?,
            );
        }
        let weights = PerModel(weights.try_into().map_err(|_| anyhow::anyhow!("one publisher per model"))?);
        let ctl = session
            .declare_publisher(keys.ctl(CtlTarget::All))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the control publisher: {e}"))?;
        let latest: Arc<Mutex<PerModel<Option<Vec<u8>>>>> = Arc::new(Mutex::new(PerModel::default()));
        let _queryable = {
            let (latest, keys) = (latest.clone(), keys.clone());
            session
                .declare_queryable(keys.weights_latest_all())
                .callback(move |query| {
                    let asked = query.key_expr().clone();
                    let slots = latest.lock().unwrap().clone();
                    for (model, slot) in slots.iter() {
                        let key = keys.weights_latest(model);
                        let Ok(k) = KeyExpr::try_from(key.clone()) else { continue };
                        if let (true, Some(bytes)) = (asked.intersects(&k), slot)
                            && let Err(e) = query.reply(key, bytes.clone()).wait()
                        {
                            tracing::warn!("answering a latest-weights query: {e}");
                        }
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the latest-weights queryable: {e}"))?
        };
        let (keys, run_id) = (keys.clone(), cfg.run_id.clone());
        let boot = rand::random();
        Ok(Wires { session, keys, run_id, experience, stats, alive, weights, ctl, latest, _queryable, boot })
    }

    /// Tells every actor the learner knows how far it holds the actor's batches durably.
    fn acknowledge(&self, learner: &Learner) {
        for (actor, next) in learner.acknowledgements() {
            let ack = proto::Ack::new(&self.run_id, actor, self.boot, next);
            if let Err(e) = self.session.put(self.keys.ack(actor), proto::encode(&ack)).wait() {
                tracing::debug!(actor, "acknowledging: {e}");
            }
        }
    }

    /// Publishes the learner's due weights messages and keeps them for the queryable.
    fn broadcast(&self, learner: &mut Learner) -> anyhow::Result<()> {
        let msgs = learner.broadcast()?;
        let mut slots = self.latest.lock().unwrap();
        for msg in &msgs {
            let bytes = proto::encode(msg);
            learner.metrics.broadcast_bytes.inc_by(bytes.len() as u64);
            if let Err(e) = self.weights[msg.model].put(bytes.clone()).wait() {
                tracing::warn!("broadcasting {} weights: {e}", msg.model);
            }
            slots[msg.model] = Some(bytes);
        }
        Ok(())
    }

    /// Tells every actor the rate limiter's state: hold (inserts ran ahead) or release.
    fn pace(&self, learner: &Learner, allowed: bool) {
        let command = if allowed { ControlCommand::Release } else { ControlCommand::Hold };
        let msg = Control::new(&self.run_id, command);
        if let Err(e) = self.ctl.put(proto::encode(&msg)).wait() {
            tracing::warn!("sending {command:?} to the actors: {e}");
        }
        learner.metrics.held.set(!allowed as i64);
    }

    /// Stops the local actors and takes in the batches they send while they go (until 300 ms
    /// pass without one, 5 s at most).
    fn drain_stopping(&self, mut launcher: Launcher, learner: &mut Learner) {
        self.acknowledge(learner);
        launcher.stop(Duration::from_secs(5));
        let quiet = Duration::from_millis(300);
        let (t_stop, mut last) = (Instant::now(), Instant::now());
        while last.elapsed() < quiet && t_stop.elapsed() < Duration::from_secs(5) {
            match self.experience.try_recv() {
                Ok(Some(sample)) => {
                    let key_actor = proto::actor_from_key(sample.key_expr().as_str());
                    let _ = learner.accept(&sample.payload().to_bytes(), key_actor);
                    last = Instant::now();
                }
                _ => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    }
}

/// The training loop's state between iterations: its clocks, the pacing it last sent, the
/// actors it sees, the rejections it has warned about.
struct Training {
    run_dir: PathBuf,
    t0: Instant,
    wall_before: f64,
    clock: StageClock,
    inserting: bool,
    last_pace: Instant,
    pace_now: bool,
    alive: Alive,
    warned: BTreeSet<(proto::RejectReason, u32)>,
    last_progress: Instant,
    steps_at_progress: u64,
    /// When the acknowledgements last went out.
    last_ack: Instant,
    /// The process's start, and its DQN updates then (None once its first update is logged): for
    /// the `first_update` status line.
    started: Instant,
    first_update: Option<u64>,
}

impl Training {
    fn new(learner: &Learner, run_dir: &Path, wall_before: f64, started: Instant) -> Training {
        Training {
            run_dir: run_dir.to_path_buf(),
            t0: Instant::now(),
            wall_before,
            clock: StageClock::new(),
            // actors start held: the first pacing message goes out at once
            inserting: true,
            last_pace: Instant::now().checked_sub(Duration::from_secs(2)).unwrap_or_else(Instant::now),
            pace_now: false,
            alive: Alive::new(),
            warned: BTreeSet::new(),
            last_progress: Instant::now(),
            steps_at_progress: learner.counters.env_steps,
            last_ack: Instant::now(),
            started,
            first_update: Some(learner.counters.dqn_updates),
        }
    }

    /// Seconds of the run, across resumes.
    fn wall(&self) -> f64 {
        self.wall_before + self.t0.elapsed().as_secs_f64()
    }

    /// Iterates until a signal or a budget stops the run; returns why it stopped.
    fn run(
        &mut self,
        learner: &mut Learner,
        records: &mut Records,
        wires: &Wires,
        mut launcher: Option<&mut Launcher>,
        stop: &Stop,
    ) -> anyhow::Result<&'static str> {
        let l = learner.cfg.learner.clone();
        loop {
            self.clock.lap(Stage::Progress);
            if stop.is_set() {
                return Ok("signal");
            }
            if l.max_env_steps > 0 && learner.counters.env_steps >= l.max_env_steps {
                return Ok("env-step budget");
            }
            if l.max_seconds > 0.0 && self.wall() >= l.max_seconds {
                return Ok("time budget");
            }
            // 1. experience
            let mut drained = 0u32;
            while let Ok(Some(sample)) = wires.experience.try_recv() {
                drained += 1;
                take_experience(learner, &sample, &mut self.warned);
            }
            if drained > 0 {
                learner.metrics.queue_depth.observe(drained as f64);
            }
            self.clock.lap(Stage::Experience);
            // 2. episode reports and liveliness
            self.reports(learner, records, wires)?;
            if let Some(launcher) = launcher.as_deref_mut() {
                let n = launcher.supervise();
                learner.metrics.actor_restarts.inc_by(n as u64);
            }
            self.clock.lap(Stage::Reports);
            // 3. the rate limiter's other half: hold the actors while inserts run ahead (said
            // again every 2 s for actors that joined since)
            let allowed = learner.inserts_allowed();
            if allowed != self.inserting
                || self.pace_now
                || self.last_pace.elapsed() >= Duration::from_secs(2)
            {
                wires.pace(learner, allowed);
                (self.inserting, self.last_pace, self.pace_now) = (allowed, Instant::now(), false);
            }
            self.clock.lap(Stage::Pace);
            // 4. training
            let it = learner.iterate()?;
            if let Some(at_start) = self.first_update
                && learner.counters.dqn_updates > at_start
            {
                let (seconds, replay) = (self.started.elapsed().as_secs_f64(), learner.replay.len() as u64);
                tracing::info!(seconds, replay, "first DQN update of this process");
                node::status::append(&self.run_dir, node::status::Event::FirstUpdate { seconds, replay });
                self.first_update = None;
            }
            self.clock.lap(Stage::Update);
            if it.broadcast {
                wires.broadcast(learner)?;
                self.clock.lap(Stage::Broadcast);
            }
            log_housekeeping(
                &learner.housekeeping(records, &self.run_dir, self.wall())?,
                "greedy evaluation",
            );
            self.clock.lap(Stage::Housekeeping);
            if !it.worked {
                // nothing to do until experience arrives: wait for it, not a fixed nap
                let arrived = wires.experience.recv_timeout(IDLE_WAIT);
                self.clock.lap(Stage::Idle);
                if let Ok(Some(sample)) = arrived {
                    take_experience(learner, &sample, &mut self.warned);
                    self.clock.lap(Stage::Experience);
                }
            }
            // 5. bookkeeping
            if self.last_ack.elapsed().as_secs_f64() >= l.ack_every_s {
                wires.acknowledge(learner);
                self.last_ack = Instant::now();
            }
            if self.last_progress.elapsed().as_secs_f64() >= l.progress_every_s {
                self.progress(learner, records);
            }
        }
    }

    /// Takes in the actors' episode reports and liveliness changes.
    fn reports(&mut self, learner: &mut Learner, records: &mut Records, wires: &Wires) -> anyhow::Result<()> {
        let limits = Limits::default();
        while let Ok(Some(sample)) = wires.stats.try_recv() {
            // an actor speaks for its own sequence only (the key it may publish on, SPEC §6)
            let key_actor = proto::actor_from_key(sample.key_expr().as_str());
            match proto::decode_report(&sample.payload().to_bytes(), &limits) {
                Ok(ActorReport::Stats { run_id, actor_id, finished, weights, resend_from, .. })
                    if run_id == wires.run_id =>
                {
                    learner.actor_versions(actor_id, &weights);
                    learner.record_episodes(records, self.wall(), actor_id, &finished)?;
                    if key_actor == Some(actor_id) {
                        learner.actor_floor(actor_id, resend_from);
                    }
                }
                Ok(ActorReport::Hello { run_id, actor_id, pid, condition, next_seq, .. }) => {
                    tracing::info!(actor = actor_id, pid, condition = %condition, next_seq, "actor joined");
                    if run_id == wires.run_id && key_actor == Some(actor_id) {
                        learner.actor_started(actor_id, next_seq);
                    }
                    // a new actor starts held: tell it the limiter's state now, not at the next
                    // 2-s repeat (which cost every run ~2 s of idle start-up)
                    self.pace_now = true;
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("refused a stats message: {e}"),
            }
        }
        while let Ok(Some(sample)) = wires.alive.try_recv() {
            if let Some(id) = proto::actor_from_key(sample.key_expr().as_str()) {
                let put = sample.kind() == SampleKind::Put;
                self.alive.event(id, put);
                self.pace_now |= put;
            }
        }
        self.alive.resync(&wires.session, &wires.keys);
        learner.metrics.actors_alive.set(self.alive.ids.len() as i64);
        Ok(())
    }

    /// The progress line on stderr, the loop's stage seconds exported, a status line.
    fn progress(&mut self, learner: &Learner, records: &Records) {
        let secs = self.last_progress.elapsed().as_secs_f64();
        let c = &learner.counters;
        eprintln!(
            "[{:>6.0}s] {:>7.0} steps/s | env steps {:>8} | episodes {:>6} | median return {:>7.2} | v{} | actors alive {} | replay {} | updates wm {} bridge {} dqn {} | loss {:.3}/{:.3}/{:.3}",
            self.wall(),
            (c.env_steps - self.steps_at_progress) as f64 / secs,
            c.env_steps,
            records.episodes(),
            records.median_recent(),
            c.version,
            self.alive.ids.len(),
            learner.replay.len(),
            c.wm_updates,
            c.bridge_updates,
            c.dqn_updates,
            learner.last_loss[ModelId::WorldModel],
            learner.last_loss[ModelId::Bridge],
            learner.last_loss[ModelId::Dqn],
        );
        self.clock.export(&learner.metrics.loop_seconds);
        let (env_steps, dqn_updates, episodes, version) =
            (c.env_steps, c.dqn_updates, records.episodes(), c.version);
        node::status::append(
            &self.run_dir,
            node::status::Event::Progress { env_steps, dqn_updates, episodes, version },
        );
        self.steps_at_progress = c.env_steps;
        self.last_progress = Instant::now();
    }
}

/// The actors that hold a liveliness token. Kept from the liveliness subscriber's events, and
/// replaced every [`Alive::RESYNC`] by the answer of a liveliness query, so that an event Zenoh
/// never delivered (seen through a router that closed a cut actor's session: the token's delete
/// arrived late and under another id) leaves the count wrong for seconds, not for the rest of the
/// run (DECISIONS 78).
struct Alive {
    ids: BTreeSet<u32>,
    query: Option<(zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>, BTreeSet<u32>)>,
    next: Instant,
}

impl Alive {
    const RESYNC: Duration = Duration::from_secs(2);

    fn new() -> Alive {
        Alive { ids: BTreeSet::new(), query: None, next: Instant::now() + Alive::RESYNC }
    }

    fn event(&mut self, id: u32, put: bool) {
        // a query under way may have answered before this event: its answer must include it
        if let Some((_, seen)) = self.query.as_mut() {
            if put {
                seen.insert(id);
            } else {
                seen.remove(&id);
            }
        }
        if put {
            self.ids.insert(id);
        } else if self.ids.remove(&id) {
            tracing::warn!(actor = id, "actor left (liveliness token gone)");
        }
    }

    /// Starts a liveliness query when one is due; takes its answer once Zenoh has finished it.
    fn resync(&mut self, session: &zenoh::Session, keys: &Keys) {
        if self.query.is_none() && Instant::now() >= self.next {
            self.next = Instant::now() + Alive::RESYNC;
            match session.liveliness().get(keys.actors_all()).timeout(Alive::RESYNC / 2).wait() {
                Ok(rx) => self.query = Some((rx, BTreeSet::new())),
                Err(e) => tracing::debug!("liveliness query: {e}"),
            }
        }
        let Some((rx, seen)) = self.query.as_mut() else { return };
        loop {
            match rx.try_recv() {
                Ok(Some(reply)) => {
                    if let Ok(sample) = reply.result()
                        && let Some(id) = proto::actor_from_key(sample.key_expr().as_str())
                    {
                        seen.insert(id);
                    }
                }
                Ok(None) => return,
                Err(_) => break, // the query is finished
            }
        }
        let (_, seen) = self.query.take().expect("a query");
        for id in self.ids.difference(&seen) {
            tracing::warn!(actor = id, "actor left (its liveliness token is gone from the query's answer)");
        }
        for id in seen.difference(&self.ids) {
            tracing::info!(actor = id, "actor alive (seen by the liveliness query)");
        }
        self.ids = seen;
    }
}

/// How long the loop waits for experience when it has nothing else to do.
const IDLE_WAIT: Duration = Duration::from_millis(5);

/// The stages of one pass of the training loop, for `mindbridge_learner_loop_seconds_total` and
/// `summary.json`: where a real run's time goes beside the updates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum Stage {
    /// Draining experience and `Learner::accept` (validation, replay insert).
    Experience,
    /// Episode reports, liveliness, supervising local actors.
    Reports,
    /// The rate limiter's hold/release messages.
    Pace,
    /// `Learner::iterate`: sampling and the updates.
    Update,
    /// Exporting, encoding and publishing weights.
    Broadcast,
    /// Greedy evaluation, curves, checkpoints.
    Housekeeping,
    /// Waiting for experience (nothing to train on: the actors are the bottleneck).
    Idle,
    /// The budget checks and the progress line.
    Progress,
    /// After the loop: stopping the local actors and taking their last batches, the last
    /// evaluation and checkpoint.
    Finish,
}

/// Wall time per stage: each `lap` charges the time since the previous one to its stage.
pub struct StageClock {
    last: Instant,
    seconds: [f64; Stage::VARIANTS.len()],
    exported: [f64; Stage::VARIANTS.len()],
}

impl StageClock {
    pub fn new() -> StageClock {
        StageClock {
            last: Instant::now(),
            seconds: [0.0; Stage::VARIANTS.len()],
            exported: [0.0; Stage::VARIANTS.len()],
        }
    }

    pub fn lap(&mut self, stage: Stage) {
        let now = Instant::now();
        self.seconds[stage as usize] += (now - self.last).as_secs_f64();
        self.last = now;
    }

    pub fn seconds(&self, stage: Stage) -> f64 {
        self.seconds[stage as usize]
    }

    /// Adds what was charged since the last export to the counter.
    pub fn export(&mut self, counter: &prometheus::CounterVec) {
        for &stage in Stage::VARIANTS {
            let i = stage as usize;
            counter.with_label_values(&[<&str>::from(stage)]).inc_by(self.seconds[i] - self.exported[i]);
            self.exported[i] = self.seconds[i];
        }
    }
}

impl Default for StageClock {
    fn default() -> Self {
        Self::new()
    }
}

/// `RUN/summary.json`, written when the learner stops: what this process did, for tools
/// (`mbbench --only peer`) that must not read log lines. Counters are the run's totals (a resumed
/// run's include what came before); the seconds are this process's.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    pub reason: String,
    pub condition: proto::Condition,
    pub env_steps: u64,
    pub episodes: usize,
    pub dqn_updates: u64,
    pub wm_updates: u64,
    pub bridge_updates: u64,
    pub version: u64,
    /// From the start of `run` (models loaded or phase 1 run, Zenoh opened, actors started) to the summary.
    pub run_seconds: f64,
    /// Of which preparing the models (phase 1 when it ran here, else loading them).
    pub phase1_seconds: f64,
    /// The training loop alone.
    pub loop_seconds: f64,
    /// Wall seconds by [`Stage`], the loop's and the finish's.
    pub stages: std::collections::BTreeMap<String, f64>,
}

/// The run's clocks for [`RunSummary`].
struct Seconds {
    started: Instant,
    phase1: f64,
    loop_s: f64,
}

impl RunSummary {
    fn new(reason: &str, learner: &Learner, episodes: usize, s: Seconds, clock: &StageClock) -> RunSummary {
        let c = &learner.counters;
        RunSummary {
            reason: reason.to_string(),
            condition: learner.cfg.condition,
            env_steps: c.env_steps,
            episodes,
            dqn_updates: c.dqn_updates,
            wm_updates: c.wm_updates,
            bridge_updates: c.bridge_updates,
            version: c.version,
            run_seconds: s.started.elapsed().as_secs_f64(),
            phase1_seconds: s.phase1,
            loop_seconds: s.loop_s,
            stages: Stage::VARIANTS
                .iter()
                .map(|&st| (<&str>::from(st).to_string(), clock.seconds(st)))
                .collect(),
        }
    }
}

/// The summary file's name in the run directory.
pub const SUMMARY_FILE: &str = "summary.json";

fn write_summary(run_dir: &std::path::Path, summary: &RunSummary) -> anyhow::Result<()> {
    let path = run_dir.join(SUMMARY_FILE);
    let text = serde_json::to_string_pretty(summary)?;
    fsio::write_atomic(&path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// Accepts one experience message; a rejection is counted by [`Learner::accept`] and logged once
/// per reason and peer.
fn take_experience(
    learner: &mut Learner,
    sample: &zenoh::sample::Sample,
    warned: &mut BTreeSet<(proto::RejectReason, u32)>,
) {
    let key_actor = proto::actor_from_key(sample.key_expr().as_str());
    if let Err(why) = learner.accept(&sample.payload().to_bytes(), key_actor)
        && warned.insert((why.reason(), key_actor.unwrap_or(u32::MAX)))
    {
        tracing::warn!(key = %sample.key_expr(), "rejected experience (logged once per reason and peer): {why}");
    }
}
