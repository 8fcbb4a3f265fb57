//! `models bench` (issue 3 §4): decision-time latency of each belief provider and of the exact
//! bridge solve on the same problems, at batch 1 and 64, and training updates/s of the world
//! model, the bridge and the DQN at default sizes. Numbers, not asserts.

use std::path::Path;
use std::time::Instant;

use gridworld::task::PersonFollowingConfig;
use tch::{Device, Kind, Tensor};

use crate::belief::{BeliefProvider, Models, NoBelief, Perfect, Reference, Sb};
use crate::bridge::{BridgeConfig, BridgeTrainer, reference_rollout};
use crate::dqn::{Dqn, DqnBatch, DqnConfig};
use crate::rollouts::Rollouts;
use crate::tensors::ObsTensors;
use crate::weights::{WeightsError, arch_hash, file_name, load_file};
use crate::world_model::{WorldModelConfig, WorldModelTrainer};

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
}

/// Median milliseconds of `f` over `reps` runs after 2 warm-ups.
fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[t.len() / 2]
}

/// Runs every measurement and returns the markdown tables. With `weights` (a `models pretrain`
/// output folder) the world model and bridge are the trained ones; otherwise freshly initialised:
/// latency and throughput do not depend on the values, but the exact solve's iteration count does
/// (it is reported beside it).
pub fn run(device: Device, reps: usize, weights: Option<&Path>) -> Result<String, BenchError> {
    let task = PersonFollowingConfig::default();
    let data = Rollouts::collect(task, 2048, 7, 0.5);
    let mut wm = WorldModelTrainer::new(&WorldModelConfig::default(), device)?;
    let mut bridge = BridgeTrainer::new(&BridgeConfig::default(), device)?;
    if let Some(dir) = weights {
        let arch = arch_hash(&wm.vs, &wm.model.cfg.arch());
        load_file(&mut wm.vs, dir.join(file_name(proto::ModelId::WorldModel)), &arch)?;
        let arch = arch_hash(&bridge.vs, &bridge.bridge.cfg.arch());
        load_file(&mut bridge.vs, dir.join(file_name(proto::ModelId::Bridge)), &arch)?;
    }
    let models = Models { world_model: &wm.model, bridge: Some(&bridge.bridge) };
    let mut out = String::new();
    out += "| decision-time operation | batch 1 (ms) | batch 64 (ms) |\n|---|---:|---:|\n";
    let batch = |b: usize| -> ObsTensors { data.tensors(&(0..b).collect::<Vec<_>>(), device) };
    let (b1, b64) = (batch(1), batch(64));
    let providers: [&dyn BeliefProvider; 4] = [&Sb, &Reference, &NoBelief, &Perfect];
    for p in providers {
        let mut row = Vec::new();
        for b in [&b1, &b64] {
            row.push(median_ms(reps, || {
                let _ = p.estimate(&models, b).unwrap().sum(Kind::Float).double_value(&[]);
            }));
        }
        out += &format!("| provider `{}` | {:.3} | {:.3} |\n", p.condition(), row[0], row[1]);
    }
    // the exact bridge on the same problems: reference kernels + Sinkhorn to the true b_n
    let mut row = Vec::new();
    let mut iters = Vec::new();
    for b in [&b1, &b64] {
        row.push(median_ms(reps, || {
            tch::no_grad(|| {
                let b0 = wm.model.belief(&b.ego);
                let bn = wm.model.belief(&b.leader);
                let r = reference_rollout(&wm.model, &b0, &b.plan);
                match crate::sinkhorn::solve(&r.kernels, &b0, &bn, 1e-6, 1000) {
                    Ok(s) => iters.push(s.iterations),
                    Err(e) => panic!("exact solve failed: {e}"),
                }
            })
        }));
    }
    iters.sort();
    out += &format!(
        "| exact bridge (kernels + Sinkhorn, tol 1e-6; median {} iterations) | {:.3} | {:.3} |\n",
        iters[iters.len() / 2],
        row[0],
        row[1]
    );

    out += "\n| training update (batch 64) | updates/s |\n|---|---:|\n";
    let mut wm_t = WorldModelTrainer::new(&WorldModelConfig::default(), device)?;
    let idx: Vec<usize> = (0..64).collect();
    let wb = data.batch(&idx, device);
    let ms = median_ms(reps, || {
        wm_t.train_step(&wb);
    });
    out += &format!("| world model | {:.1} |\n", 1e3 / ms);
    let mut br = BridgeTrainer::new(&BridgeConfig::default(), device)?;
    let ms = median_ms(reps.min(10), || {
        br.train_step(&wm.model, &b64);
    });
    out += &format!("| bridge (with the exact-bridge teacher) | {:.1} |\n", 1e3 / ms);
    let cfg = DqnConfig::default();
    let mut dqn = Dqn::new(cfg.clone(), device)?;
    let d = cfg.input_dim as i64;
    let opts = (Kind::Float, device);
    let db = DqnBatch {
        obs: Tensor::rand([64, d], opts),
        action: Tensor::randint(cfg.n_actions as i64, [64], (Kind::Int64, device)),
        reward: Tensor::rand([64], opts),
        next_obs: Tensor::rand([64, d], opts),
        terminated: Tensor::zeros([64], opts),
        discount: None,
        weights: None,
    };
    let ms = median_ms(reps, || {
        dqn.train_step(&db);
    });
    out += &format!("| DQN (double DQN, 2×256) | {:.1} |\n", 1e3 / ms);
    Ok(out)
}
