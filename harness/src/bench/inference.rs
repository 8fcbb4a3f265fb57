//! Part 2, the actor's env steps/s with inference: `ActorCore::step` with loaded (untrained)
//! weights, per protocol, belief condition and batch size, cold and warm shift cache (see the
//! [module doc](super)).

use std::time::{Duration, Instant};

use actor::ActorCore;
use anyhow::Context;
use config::Protocol;
use learner::trainer::Trainers;
use proto::Condition;
use serde_json::json;
use tch::Device;

use super::report::{Report, say};
use super::{Bench, loaded_actor, stand_in_weights};

/// One configuration of the actor table.
struct ActorRow {
    protocol: Protocol,
    condition: Condition,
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

/// Part 2: the actor table, `bench.secs` per row (the warm-up before the "warm" rows 2 000 env
/// steps with `--quick`), and the `sb`/`none` ratios.
pub fn run(rep: &mut Report, bench: &Bench) -> anyhow::Result<()> {
    let (secs, warm_env_steps) = (bench.secs, if bench.quick { 2_000 } else { WARM_ENV_STEPS });
    let mut rows = Vec::new();
    for protocol in [Protocol::Frozen, Protocol::Joint] {
        for condition in [Condition::Sb, Condition::NoBelief] {
            let mut cfg = bench.config(protocol);
            cfg.condition = condition;
            cfg.actor.send_every = 16;
            let weights = stand_in_weights(&Trainers::new(&cfg, Device::Cpu)?)?;
            for b in ACTOR_B {
                eprintln!(
                    "[mbbench] 2. actor: protocol {}, condition {condition}, B = {b}",
                    protocol.as_str()
                );
                cfg.actor.num_envs = b;
                let mut core = loaded_actor(&cfg, &weights)?;
                for _ in 0..2 {
                    core.step()?; // first libtorch calls allocate
                }
                rows.push(time_actor(&mut core, protocol, condition, b, "cold", secs)?);
                if b == ACTOR_B[ACTOR_B.len() - 1] {
                    eprintln!("[mbbench] 2. actor: warming the shift cache for {warm_env_steps} env steps");
                    while core.env_steps < warm_env_steps {
                        core.step()?;
                    }
                    rows.push(time_actor(&mut core, protocol, condition, b, "warm", secs)?);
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
            r.condition,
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
            "part": "actor", "protocol": r.protocol.as_str(), "belief": r.condition.as_str(), "b": r.b,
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
            let rate = |condition| {
                rows.iter()
                    .find(|r| {
                        r.protocol == protocol && r.condition == condition && r.b == b && r.cache == cache
                    })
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
    condition: Condition,
    b: usize,
    cache: &'static str,
    secs: f64,
) -> anyhow::Result<ActorRow> {
    let before = core.cache_stats().unwrap_or_default();
    let mut row = ActorRow {
        protocol,
        condition,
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
