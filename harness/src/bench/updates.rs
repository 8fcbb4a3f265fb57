//! Part 3, the learner's updates/s on a full replay: each update alone and `Learner::iterate`
//! under the joint protocol; the DQN update with stored beliefs against the bare MLP update, and
//! `iterate`, under the frozen protocol (see the [module doc](super)).

use std::time::Instant;

use actor::ActorCore;
use anyhow::{Context, anyhow, bail};
use config::{Protocol, RunConfig};
use learner::core::Learner;
use learner::replay::Replay;
use learner::trainer::{FlushSubnormals, Trainers};
use models::dqn::{Dqn, DqnBatch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use tch::{Device, Kind, Tensor};

use super::process::{Mem, thread_cpu_time};
use super::report::{Report, say};
use super::{ACTOR_ID, Bench, loaded_actor, range, stand_in_weights};

/// Alternating rounds of the frozen DQN update and the bare MLP update.
const LEARNER_ROUNDS: usize = 8;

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
pub struct LearnerRss {
    pub rss: u64,
    pub capacity: usize,
    pub filled: usize,
}

/// Part 3: times the learner under both protocols, `bench.secs` per row; returns this process's
/// memory with the frozen-protocol learner alive (part 4's learner-like row).
pub fn run(rep: &mut Report, bench: &Bench) -> anyhow::Result<LearnerRss> {
    let mut rows = joint_updates(bench)?;
    let (frozen, ratios, rss) = frozen_updates(bench)?;
    rows.extend(frozen);
    let cfg = bench.config(Protocol::Frozen);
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
fn joint_updates(bench: &Bench) -> anyhow::Result<Vec<UpdateRow>> {
    let secs = bench.secs;
    let mut cfg = bench.config(Protocol::Joint);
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
fn frozen_updates(bench: &Bench) -> anyhow::Result<(Vec<UpdateRow>, Vec<f64>, LearnerRss)> {
    let secs = bench.secs;
    let mut cfg = bench.config(Protocol::Frozen);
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
        rss: Mem::of_self().map_or(0, |m| m.rss),
        capacity: cfg.learner.replay_capacity,
        filled: learner.replay.len(),
    };
    Ok((rows, ratios, rss))
}
