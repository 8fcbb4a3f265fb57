//! Serial mode: the learner and N actors in one process and one thread, for debugging and tests.
//! The same [`ActorCore`] and [`Learner`] as the distributed run, the same wire encoding (every
//! batch and weights message goes through `proto`'s encoder and decoder), the same schedule
//! ([`Learner::housekeeping`] and [`Learner::finish`]: evaluations, checkpoints, episode counting),
//! no Zenoh and no clock: the budget is counted in environment steps and the schedule's wall time
//! stays 0 (so its timed items, checkpoints and curve refreshes, happen once, at the end, and the
//! CSVs carry no times), so a seed gives the same run, byte for byte, every time.

use std::path::Path;

use actor::ActorCore;
use config::RunConfig;
use learner::core::Learner;
use learner::records::Records;
use serde::Serialize;
use sha2::{Digest, Sha256};

/// What a serial run ended with (printed as one JSON line).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub env_steps: u64,
    pub iterations: u64,
    pub wm_updates: u64,
    pub bridge_updates: u64,
    pub dqn_updates: u64,
    pub version: u64,
    pub episodes: u64,
    pub mean_return: f64,
    pub last_eval_mean: Option<f64>,
    /// SHA-256 of the final DQN weights (variable names and f32 values, in name order).
    pub dqn_sha256: String,
}

/// Runs until `learner.max_env_steps` (which must be set).
pub fn run(cfg: &RunConfig, run_dir: &Path, num_actors: usize) -> anyhow::Result<Summary> {
    anyhow::ensure!(
        cfg.learner.max_env_steps > 0,
        "serial mode needs learner.max_env_steps > 0 (its budget)"
    );
    tch::set_num_threads(1);
    learner::run::write_config(cfg, run_dir)?;
    let device = tch::Device::Cpu;
    let mut learner = Learner::new(cfg, device)?;
    learner.prepare_models(run_dir)?;
    let mut records =
        Records::open(run_dir, &format!("{} - condition {} (serial)", cfg.run_id, cfg.condition))?;
    let mut actors: Vec<ActorCore> = (0..num_actors.max(1) as u32)
        .map(|i| ActorCore::new(cfg, i, num_actors.max(1), device))
        .collect::<anyhow::Result<_>>()?;
    let limits = proto::Limits::default();
    let (mut return_sum, mut last_eval) = (0.0, None);
    // serial mode's clock (see the module doc)
    let wall_s = 0.0;
    let deliver = |learner: &mut Learner, actors: &mut [ActorCore]| -> anyhow::Result<()> {
        for msg in learner.broadcast()? {
            let wire = proto::encode(&msg);
            let msg =
                proto::decode_weights(&wire, &limits).map_err(|e| anyhow::anyhow!("own weights: {e}"))?;
            for a in actors.iter_mut() {
                a.models.apply(&msg)?;
            }
        }
        Ok(())
    };
    deliver(&mut learner, &mut actors)?;
    while learner.counters.env_steps < cfg.learner.max_env_steps {
        // the rate limiter's other half: no stepping while inserts run ahead of the sampling
        for a in actors.iter_mut() {
            if !learner.inserts_allowed() {
                break;
            }
            let out = a.step()?;
            if let Some(batch) = out.batch {
                let wire = proto::encode(&batch);
                learner.accept(&wire, Some(a.id)).map_err(|e| anyhow::anyhow!("own batch rejected: {e}"))?;
            }
            let finished = a.take_finished();
            for e in &finished {
                return_sum += e.episode_return as f64;
            }
            learner.record_episodes(&mut records, wall_s, a.id, &finished)?;
        }
        let it = learner.iterate()?;
        if it.broadcast {
            deliver(&mut learner, &mut actors)?;
        }
        let done = learner.housekeeping(&mut records, run_dir, wall_s)?;
        if let Some(r) = done.evaluation {
            last_eval = Some(r.mean_return);
        }
    }
    if let Some(r) = learner.finish(&mut records, run_dir, wall_s)?.evaluation {
        last_eval = Some(r.mean_return);
    }
    // the tensors only: safetensors metadata is a hash map, its order differs between processes
    let mut hasher = Sha256::new();
    let vars = learner.trainers.dqn.online_vs().variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for name in names {
        let t = vars[name].to_kind(tch::Kind::Float).flatten(0, -1);
        hasher.update(name.as_bytes());
        for x in Vec::<f32>::try_from(&t)? {
            hasher.update(x.to_le_bytes());
        }
    }
    let c = &learner.counters;
    Ok(Summary {
        env_steps: c.env_steps,
        iterations: c.iterations,
        wm_updates: c.wm_updates,
        bridge_updates: c.bridge_updates,
        dqn_updates: c.dqn_updates,
        version: c.version,
        episodes: c.episodes,
        mean_return: if c.episodes == 0 { f64::NAN } else { return_sum / c.episodes as f64 },
        last_eval_mean: last_eval,
        dqn_sha256: format!("{:x}", hasher.finalize()),
    })
}
