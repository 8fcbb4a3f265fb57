//! Offline pre-training and its quality report (issue 3 §3): collect person-following rollouts,
//! train the world model, then the bridge, and measure on held-out data.
//!
//! Measured: cell reconstruction accuracy of q(s|o) → p(o|s); next-observation accuracy of
//! decode(Ṫ(s, a)) against o_{t+1}; and for the leader's belief, per provider, the mean
//! KL(b_n ‖ b̂) to the counterfactual target b_n = q(s | leader_image) and the accuracy of the
//! decoded leader view against the true leader view.

use anyhow::Context as _;
use gridworld::task::PersonFollowingConfig;
use proto::ModelId;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind};

use crate::belief::{BeliefProvider, Models, NoBelief, Perfect, Reference, Sb};
use crate::bridge::{BridgeConfig, BridgeTrainer, factor_kl};
use crate::diagnostics::{self, ChainReport};
use crate::progress::Progress;
use crate::rollouts::Rollouts;
use crate::world_model::{WorldModelConfig, WorldModelEval, WorldModelTrainer};
pub use config::PretrainSizes;

/// The quality report a pre-trained folder holds beside its weights ([`crate::weights::PRETRAINED`]).
pub const REPORT_FILE: &str = "report.md";

/// What to run.
#[derive(Clone, Debug)]
pub struct PretrainConfig {
    pub task: PersonFollowingConfig,
    pub world_model: WorldModelConfig,
    pub bridge: BridgeConfig,
    pub sizes: PretrainSizes,
    pub seed: u64,
    pub device: Device,
    /// Seconds between progress lines on stderr (5; 0: none).
    pub progress_every_s: f64,
    /// A trained world model's weights file to load instead of training one (`models pretrain
    /// --world-model FILE`): phase 1 then trains only the bridge on it, for a bridge variant
    /// beside the same world model (the `sb-plan` control's bridge without pose tokens, or one at
    /// another decision-time temperature).
    pub world_model_from: Option<std::path::PathBuf>,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            task: PersonFollowingConfig::default(),
            world_model: WorldModelConfig::default(),
            bridge: BridgeConfig::default(),
            sizes: PretrainSizes::default(),
            seed: 0,
            device: Device::Cpu,
            progress_every_s: 5.0,
            world_model_from: None,
        }
    }
}

/// One provider's held-out quality.
#[derive(Clone, Debug)]
pub struct ProviderQuality {
    pub name: &'static str,
    /// Mean per-factor KL(b_n ‖ b̂).
    pub kl: f64,
    /// Cells of decode(mode b̂) equal to the true leader view.
    pub leader_view_acc: f64,
}

/// The report.
pub struct PretrainReport {
    pub world_model: WorldModelEval,
    pub providers: Vec<ProviderQuality>,
    /// Whether the reference chain transports (on the first 512 held-out problems).
    pub chain: ChainReport,
    pub wm: WorldModelTrainer,
    pub bridge: BridgeTrainer,
    /// Wall time of each stage: data collection, world model, bridge, held-out report.
    pub seconds_data: f64,
    pub seconds_wm: f64,
    /// World-model restarts after a collapsed start.
    pub restarts: usize,
    pub seconds_bridge: f64,
    pub seconds_report: f64,
}

/// Trains a world model on `data` for `steps` updates of `batch` random tuples. A fraction of
/// initialisations collapses to a constant code on this data (docs/DECISIONS.md): after
/// `steps / 4` updates the model is probed, and if it reconstructs no better than predicting each
/// cell's most frequent class (+ 2 points) it restarts from a fresh initialisation, at most
/// `max_restarts` times. Returns the trainer and the number of restarts.
#[allow(clippy::too_many_arguments)]
pub fn train_world_model(
    cfg: &WorldModelConfig,
    data: &Rollouts,
    steps: usize,
    batch: usize,
    rng: &mut ChaCha8Rng,
    device: Device,
    progress_every_s: f64,
    max_restarts: usize,
) -> Result<(WorldModelTrainer, usize), tch::TchError> {
    let probe: Vec<usize> = (0..data.len().min(1000)).collect();
    let constant = data.constant_accuracy(&probe);
    let probe_batch = data.batch(&probe, device);
    let mut restarts = 0;
    'attempt: loop {
        let mut wm = WorldModelTrainer::new(cfg, device)?;
        let mut progress = Progress::new("world model", "updates", steps, progress_every_s);
        for step in 1..=steps {
            let idx: Vec<usize> = (0..batch).map(|_| rng.random_range(0..data.len())).collect();
            let s = wm.train_step(&data.batch(&idx, device));
            progress.tick(step, Some(s.loss), || {
                format!(
                    "recon {:.4} trans_kl {:.4} next {:.4} tau {:.3}",
                    s.recon, s.trans_kl, s.next_recon, s.tau
                )
            });
            if step == steps / 4 && restarts < max_restarts {
                let acc = wm.evaluate(&probe_batch).recon_acc;
                if acc < constant + 0.02 {
                    restarts += 1;
                    eprintln!(
                        "world model collapsed to a constant code (reconstruction {:.1} % vs {:.1} % for the per-cell mode) after {step} updates: restart {restarts}",
                        100.0 * acc,
                        100.0 * constant
                    );
                    continue 'attempt;
                }
            }
        }
        progress.finish(steps);
        return Ok((wm, restarts));
    }
}

/// A world model of `cfg`'s architecture with the weights of the file at `path` (written by
/// [`PretrainReport::save`]); its update count is the file's.
pub fn load_world_model(
    cfg: &WorldModelConfig,
    path: &std::path::Path,
    device: Device,
) -> anyhow::Result<WorldModelTrainer> {
    let mut wm = WorldModelTrainer::new(cfg, device)?;
    let arch = crate::weights::arch_hash(&wm.vs, &cfg.arch());
    let meta = crate::weights::load_file(&mut wm.vs, path, &arch)
        .with_context(|| format!("loading the world model {} ({})", path.display(), cfg.arch()))?;
    wm.step = meta.step;
    Ok(wm)
}

/// The world model's accuracies over `chunks` of `data`, weighted by chunk size.
fn evaluate_world_model(
    wm: &WorldModelTrainer,
    data: &Rollouts,
    chunks: &[&[usize]],
    device: Device,
) -> WorldModelEval {
    let total: usize = chunks.iter().map(|c| c.len()).sum();
    let mut eval = WorldModelEval::default();
    for c in chunks {
        let e = wm.evaluate(&data.batch(c, device));
        let w = c.len() as f64 / total as f64;
        eval.recon_acc += w * e.recon_acc;
        eval.next_acc += w * e.next_acc;
    }
    eval
}

/// Collects, trains and measures.
pub fn run(cfg: &PretrainConfig) -> anyhow::Result<PretrainReport> {
    tch::manual_seed(cfg.seed as i64);
    let t_data = std::time::Instant::now();
    let every = cfg.progress_every_s;
    let sizes = &cfg.sizes;
    let mut progress = Progress::new("data collection", "tuples", sizes.tuples, every);
    let (task, frac) = (cfg.task, sizes.expert_frac);
    // the held-out stream on a second thread (pure simulation, no libtorch): the same data as
    // collecting the two one after the other
    let (train, test) = std::thread::scope(|scope| {
        let test = scope.spawn(|| Rollouts::collect(task, sizes.held_out, cfg.seed + 1_000_003, frac));
        let train = Rollouts::collect_observed(task, sizes.tuples, cfg.seed, frac, |i| {
            progress.tick(i + 1, None, String::new)
        });
        (train, test.join().expect("the held-out collection does not panic"))
    });
    progress.finish(sizes.tuples);
    let seconds_data = t_data.elapsed().as_secs_f64();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xb47c);

    let t0 = std::time::Instant::now();
    let (wm, restarts) = match &cfg.world_model_from {
        Some(path) => (load_world_model(&cfg.world_model, path, cfg.device)?, 0),
        None => train_world_model(
            &cfg.world_model,
            &train,
            cfg.sizes.wm_steps,
            cfg.sizes.batch,
            &mut rng,
            cfg.device,
            every,
            3,
        )?,
    };
    let seconds_wm = t0.elapsed().as_secs_f64();
    if every > 0.0 {
        // the same measures on (up to 8 000) training tuples: the gap to the held-out ones
        // below is what the model did not generalise
        let seen: Vec<usize> = (0..train.len().min(8_000)).collect();
        let chunks: Vec<&[usize]> = seen.chunks(512).collect();
        let e = evaluate_world_model(&wm, &train, &chunks, cfg.device);
        eprintln!(
            "world model on training data: reconstruction {:.2} %, next step {:.2} %",
            100.0 * e.recon_acc,
            100.0 * e.next_acc
        );
    }
    let mut sample =
        |n: usize| -> Vec<usize> { (0..sizes.bridge_batch).map(|_| rng.random_range(0..n)).collect() };

    let t1 = std::time::Instant::now();
    let mut bridge = BridgeTrainer::new(&cfg.bridge, cfg.device)?;
    let mut progress = Progress::new("bridge", "updates", sizes.bridge_steps, every);
    for step in 1..=sizes.bridge_steps {
        let s = bridge.train_step(&wm.model, &train.tensors(&sample(train.len()), cfg.device));
        progress.tick(step, Some(s.loss), || {
            format!("endpoint_kl {:.4} path_kl {:.4} distill {:.4}", s.endpoint_kl, s.path_kl, s.distill)
        });
    }
    progress.finish(sizes.bridge_steps);
    let seconds_bridge = t1.elapsed().as_secs_f64();

    // held-out evaluation, in fixed chunks over the whole held-out set
    let t2 = std::time::Instant::now();
    let mut idx: Vec<usize> = (0..test.len()).collect();
    idx.shuffle(&mut rng);
    let chunks: Vec<&[usize]> = idx.chunks(512).collect();
    let weight = |c: &[usize]| c.len() as f64 / test.len() as f64;
    let eval = evaluate_world_model(&wm, &test, &chunks, cfg.device);
    let providers: [&dyn BeliefProvider; 4] = [&Sb, &Reference, &NoBelief, &Perfect];
    let models = Models { world_model: &wm.model, bridge: Some(&bridge.bridge) };
    let mut quality = Vec::new();
    let batches = providers.len() * chunks.len();
    let mut progress = Progress::new("held-out report", "batches", batches, every);
    for (i, p) in providers.into_iter().enumerate() {
        let (mut kl, mut acc) = (0.0, 0.0);
        for (j, c) in chunks.iter().enumerate() {
            let b = test.tensors(c, cfg.device);
            let est = p.estimate(&models, &b).expect("the bridge is present");
            let (k, a) = tch::no_grad(|| {
                let target = wm.model.belief(&b.leader);
                let k = factor_kl(&target, &est).double_value(&[]);
                let view = wm.model.decode_mode(&est).eq_tensor(&b.leader.reshape([c.len() as i64, -1]));
                (k, view.to_kind(Kind::Float).mean(Kind::Float).double_value(&[]))
            });
            kl += weight(c) * k;
            acc += weight(c) * a;
            progress.tick(i * chunks.len() + j + 1, None, String::new);
        }
        quality.push(ProviderQuality { name: p.condition().as_str(), kl, leader_view_acc: acc });
    }
    let probe = chunks[0];
    let x = test.tensors(probe, cfg.device);
    let chain = diagnostics::chain(&wm.model, &x.ego, &x.leader, &x.plan, &test.batch(probe, cfg.device));
    progress.finish(batches);
    let seconds_report = t2.elapsed().as_secs_f64();
    Ok(PretrainReport {
        world_model: eval,
        providers: quality,
        chain,
        wm,
        bridge,
        seconds_data,
        seconds_wm,
        restarts,
        seconds_bridge,
        seconds_report,
    })
}

impl PretrainReport {
    /// The quality table (markdown).
    pub fn table(&self) -> String {
        let mut s = String::new();
        s += "| measure | value |\n|---|---:|\n";
        s += &format!(
            "| world model: cell reconstruction accuracy q(s|o)→p(o|s) | {:.2} % |\n",
            100.0 * self.world_model.recon_acc
        );
        s += &format!(
            "| world model: next-observation accuracy decode(Ṫ(s,a)) vs o_t+1 | {:.2} % |\n",
            100.0 * self.world_model.next_acc
        );
        s += "\n| leader belief provider | mean KL(b_n ‖ b̂) | decoded leader-view accuracy |\n|---|---:|---:|\n";
        for p in &self.providers {
            s += &format!("| {} | {:.4} | {:.2} % |\n", p.name, p.kl, 100.0 * p.leader_view_acc);
        }
        s += &self.chain.table();
        s
    }

    /// Writes `report.md` (the quality table) and the two models' weights,
    /// `world_model.safetensors` and `bridge.safetensors`, into `out`; returns the files written.
    pub fn save(
        &self,
        out: &std::path::Path,
    ) -> Result<Vec<std::path::PathBuf>, crate::weights::WeightsError> {
        use crate::weights::{WeightsError, WeightsMeta, save_file};
        let io = |action: &'static str, path: &std::path::Path| {
            let path = path.to_path_buf();
            move |source| WeightsError::Io { action, path, source }
        };
        std::fs::create_dir_all(out).map_err(io("create", out))?;
        let md = out.join(REPORT_FILE);
        fsio::write_atomic(&md, self.table().as_bytes()).map_err(io("write", &md))?;
        let mut written = vec![md];
        for (name, vs, arch, step) in [
            (ModelId::WorldModel, &self.wm.vs, self.wm.model.cfg.arch(), self.wm.step),
            (ModelId::Bridge, &self.bridge.vs, self.bridge.bridge.cfg.arch(), self.bridge.step),
        ] {
            let mut meta = WeightsMeta::new(name.as_str(), vs, &arch);
            meta.step = step;
            meta.config = Some(arch.clone());
            let path = out.join(crate::weights::file_name(name));
            save_file(vs, &meta, &path)?;
            written.push(path);
        }
        Ok(written)
    }

    /// Whether the report meets the quality goals of SPEC §7's phase 1: reconstruction ≥ 99 %,
    /// next step ≥ 95 % held out, and KL sb < reference < none. The unmet goals, if any.
    pub fn unmet_goals(&self) -> Vec<String> {
        let mut out = Vec::new();
        let wm = &self.world_model;
        if wm.recon_acc < 0.99 {
            out.push(format!("reconstruction {:.2} % < 99 %", 100.0 * wm.recon_acc));
        }
        if wm.next_acc < 0.95 {
            out.push(format!("next step {:.2} % < 95 %", 100.0 * wm.next_acc));
        }
        let kl = |name: &str| self.providers.iter().find(|p| p.name == name).map_or(f64::NAN, |p| p.kl);
        if !(kl("sb") < kl("reference") && kl("reference") < kl("none")) {
            out.push(format!(
                "KL sb {:.4} < reference {:.4} < none {:.4} does not hold",
                kl("sb"),
                kl("reference"),
                kl("none")
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The whole pipeline on a small, fast configuration: a regression guard with conservative
    /// floors, not the quality goal (that is `models pretrain` at the default size, docs/RESULTS.md).
    #[test]
    fn small_pretrain_orders_the_providers() {
        let _rng = crate::pyref::torch_rng();
        let cfg = PretrainConfig {
            sizes: PretrainSizes {
                tuples: 4000,
                held_out: 600,
                wm_steps: 1200,
                batch: 64,
                bridge_steps: 150,
                ..PretrainSizes::default()
            },
            progress_every_s: 0.0,
            ..PretrainConfig::default()
        };
        let r = run(&cfg).unwrap();
        let kl = |name: &str| r.providers.iter().find(|p| p.name == name).unwrap().kl;
        let table = r.table();
        assert!(r.world_model.recon_acc > 0.85, "{table}");
        assert!(r.world_model.next_acc > 0.75, "{table}");
        assert!(kl("perfect") < 1e-6, "{table}");
        assert!(kl("sb") < 0.8 * kl("reference"), "{table}");
        assert!(kl("reference") < 0.8 * kl("none"), "{table}");
    }
}
