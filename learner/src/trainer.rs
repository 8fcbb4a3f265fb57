//! The three learners the learner process runs (SPEC §3–§5): the world model on (o_t, a_t, o_{t+1}),
//! the amortized bridge on (ego view, plan, pose → leader view), and the DQN on belief features.
//! Under the frozen protocol (SPEC §7) the world model and bridge are fixed, so the beliefs the
//! actors computed at decision time are exactly the DQN's input: it reads them straight from the
//! replay's ring and never recomputes them. Under the joint protocol they would be stale, so the
//! DQN update recomputes them for s and s' with the current models.
//!
//! The DQN update runs with subnormal floats flushed to zero ([`FlushSubnormals`]): on real
//! beliefs many ReLU units of the Q-network are inactive, their weights get zero gradients, and
//! Adam's moment estimates of those weights decay geometrically through the subnormal range,
//! where x86 arithmetic is many times slower.

use anyhow::Context;
use models::belief::{BeliefProvider, Models};
use std::cell::RefCell;
use std::num::NonZeroUsize;

use config::{Protocol, RunConfig};
use models::bridge::{BridgeStats, BridgeTrainer};
use models::cache::BeliefCache;
use models::dqn::{Dqn, DqnBatch, DqnStats};
use models::policy::{Policy, stored_dqn_input};
use models::tensors::{ObsTensors, world_model_batch};
use models::weights::{self, WeightsMeta};
use models::world_model::{WorldModelStats, WorldModelTrainer};
use obs::{Observations, Pairs};
use proto::{ModelId, SCHEMA_VERSION, WeightsMessage};
use tch::{Device, Kind, Tensor, nn};

use crate::replay::Sample;

/// World model, bridge and DQN with their optimisers.
pub struct Trainers {
    pub wm: WorldModelTrainer,
    pub bridge: BridgeTrainer,
    pub dqn: Dqn,
    provider: Box<dyn BeliefProvider>,
    /// The greedy evaluation's perspective shifts (`learner.eval_cache`): every evaluation
    /// replays the same held-out seeds, so their first states at least recur.
    eval_cache: Option<RefCell<BeliefCache>>,
    cfg: RunConfig,
    pub device: Device,
}

impl Trainers {
    pub fn new(cfg: &RunConfig, device: Device) -> anyhow::Result<Trainers> {
        Ok(Trainers {
            wm: WorldModelTrainer::new(&cfg.world_model, device)?,
            bridge: BridgeTrainer::new(&cfg.bridge, device)?,
            dqn: Dqn::new(cfg.dqn.clone(), device)?,
            provider: models::belief::provider(cfg.condition),
            eval_cache: NonZeroUsize::new(cfg.learner.eval_cache).map(|c| RefCell::new(BeliefCache::new(c))),
            cfg: cfg.clone(),
            device,
        })
    }

    /// One world-model update.
    pub fn wm_step(&mut self, s: &Sample) -> WorldModelStats {
        self.wm.train_step(&world_model_batch(s, self.device))
    }

    /// One bridge update on the s side of the sample.
    pub fn bridge_step(&mut self, s: &Sample) -> BridgeStats {
        let batch = ObsTensors::new(&s.s, self.device);
        self.bridge.train_step(&self.wm.model, &batch)
    }

    /// The policy under the current models (what the joint protocol's DQN targets read), uncached.
    pub fn policy(&self) -> Policy<'_> {
        Policy {
            models: Models { world_model: &self.wm.model, bridge: Some(&self.bridge.bridge) },
            provider: &*self.provider,
            dqn: &self.dqn,
            device: self.device,
            cache: None,
        }
    }

    /// The policy greedy evaluation acts with: [`Trainers::policy`] with the evaluation's cache,
    /// emptied whenever the world model or the bridge has changed since it was filled.
    pub fn eval_policy(&self) -> Policy<'_> {
        if let Some(c) = &self.eval_cache {
            c.borrow_mut().sync(self.wm.step, self.bridge.step);
        }
        Policy { cache: self.eval_cache.as_ref(), ..self.policy() }
    }

    /// Rows the greedy evaluation's cache holds now, and its hits and misses so far (None: off).
    pub fn eval_cache_stats(&self) -> Option<(usize, models::cache::CacheStats)> {
        self.eval_cache.as_ref().map(|c| {
            let c = c.borrow();
            (c.len(), c.stats)
        })
    }

    /// One DQN update on the gathered sample `s` (see [`Trainers::dqn_step_at`]).
    pub fn dqn_step(&mut self, s: &Sample) -> anyhow::Result<DqnStats> {
        let n = s.len();
        let pairs = Pairs { s: (0..n).collect(), next: (n..2 * n).collect(), action: s.action.clone() };
        self.dqn_update(&s.s.concat(&s.next), &pairs, &s.reward, &s.terminated)
    }

    /// One DQN update on the tuples `pairs` of rows of `rows` (the replay's row ring, or a
    /// sample's): under the frozen protocol on the beliefs shipped with them, read straight from
    /// `rows` (no gathered copy of the rows); under the joint one on beliefs recomputed with the
    /// current models. Reward and termination are the arrival's, row `pairs.next`'s.
    pub fn dqn_step_at(&mut self, rows: &Observations, pairs: &Pairs) -> anyhow::Result<DqnStats> {
        self.dqn_update(rows, pairs, &pairs.reward(rows), &pairs.terminated(rows))
    }

    fn dqn_update(
        &mut self,
        rows: &Observations,
        pairs: &Pairs,
        reward: &[f32],
        terminated: &[bool],
    ) -> anyhow::Result<DqnStats> {
        let n = pairs.len();
        let (obs, next_obs) = if self.cfg.protocol == Protocol::Frozen {
            let stored = |idx: &[usize]| {
                stored_dqn_input(rows, idx, self.dqn.config().pose_features, self.device).ok_or_else(|| {
                    anyhow::anyhow!(
                        "frozen protocol: a sampled tuple carries no beliefs (the replay admits none)"
                    )
                })
            };
            (stored(&pairs.s)?, stored(&pairs.next)?)
        } else {
            let both_rows: Vec<usize> = pairs.s.iter().chain(&pairs.next).copied().collect(); // s then s'
            let (both, _) = self.policy().dqn_input_of(&rows.gather(&both_rows))?; // [2B, D]
            (both.narrow(0, 0, n as i64), both.narrow(0, n as i64, n as i64))
        };
        let _flush = FlushSubnormals::on();
        let batch = DqnBatch {
            obs,
            action: column(&pairs.action, |&a| a as f32).to_kind(Kind::Int64),
            reward: Tensor::from_slice(reward),
            next_obs,
            terminated: column(terminated, |&t| t as u8 as f32),
            discount: None,
            weights: None,
        };
        Ok(self.dqn.train_step(&batch))
    }

    fn model(&self, model: ModelId) -> (&nn::VarStore, String, u64) {
        match model {
            ModelId::WorldModel => (&self.wm.vs, self.cfg.world_model.arch(), self.wm.step),
            ModelId::Bridge => (&self.bridge.vs, self.cfg.bridge.arch(), self.bridge.step),
            ModelId::Dqn => (self.dqn.online_vs(), self.cfg.dqn.arch(), self.dqn.updates()),
        }
    }

    /// Safetensors bytes of `model` at `version`.
    pub fn export(&self, model: ModelId, version: u64) -> anyhow::Result<(Vec<u8>, WeightsMeta)> {
        let (vs, arch, step) = self.model(model);
        let mut meta = WeightsMeta::new(model.as_str(), vs, &arch);
        meta.version = version;
        meta.step = step;
        meta.config = Some(arch);
        Ok((weights::to_bytes(vs, &meta)?, meta))
    }

    /// The weights message of `model` at `version`.
    pub fn message(&self, model: ModelId, version: u64) -> anyhow::Result<WeightsMessage> {
        let (bytes, meta) = self.export(model, version)?;
        Ok(WeightsMessage {
            schema: SCHEMA_VERSION,
            run_id: self.cfg.run_id.clone(),
            model,
            version,
            step: meta.step,
            arch_hash: meta.arch,
            safetensors: bytes,
        })
    }

    /// Loads the frozen world model and bridge of a pre-trained folder ([`crate::phase1`]).
    pub fn load_pretrained(&mut self, dir: &std::path::Path) -> anyhow::Result<()> {
        for model in models::weights::PRETRAINED {
            self.load(model, &dir.join(models::weights::file_name(model)))?;
        }
        Ok(())
    }

    /// Loads checkpointed weights of `model` (the DQN's target is re-synced to its online net).
    pub fn load(&mut self, model: ModelId, path: &std::path::Path) -> anyhow::Result<WeightsMeta> {
        let (arch_string, vs) = match model {
            ModelId::WorldModel => (self.cfg.world_model.arch(), &mut self.wm.vs),
            ModelId::Bridge => (self.cfg.bridge.arch(), &mut self.bridge.vs),
            ModelId::Dqn => (self.cfg.dqn.arch(), self.dqn.online_vs_mut()),
        };
        let arch = weights::arch_hash(vs, &arch_string);
        let meta = weights::load_file(vs, path, &arch).with_context(|| {
            let pose = match model {
                // the one config key that changes the DQN's input width alone (SPEC §5 ablation)
                ModelId::Dqn => format!(" with dqn.pose_features = {}", self.cfg.dqn.pose_features),
                // the control's bridge without pose tokens (`sb-plan`) is another architecture
                ModelId::Bridge => format!(" with bridge.pose_tokens = {}", self.cfg.bridge.pose_tokens),
                _ => String::new(),
            };
            format!("loading {model} weights into this run's model ({arch_string}{pose})")
        })?;
        match model {
            ModelId::WorldModel => self.wm.step = meta.step,
            ModelId::Bridge => self.bridge.step = meta.step,
            ModelId::Dqn => self.dqn.update_target(),
        }
        Ok(meta)
    }
}

/// `x` of each element of `of`, [n] f32.
fn column<T>(of: &[T], x: impl Fn(&T) -> f32) -> Tensor {
    Tensor::from_slice(&of.iter().map(x).collect::<Vec<f32>>())
}

/// While it lives, this thread flushes subnormal floats to zero (x86-64: the FTZ and DAZ bits of
/// MXCSR, what `torch.set_flush_denormal(True)` sets); dropping it restores the previous mode.
/// A no-op on other architectures.
///
/// Only the DQN update runs under it: an MLP with a Huber loss has no use for values below
/// 1.2e-38, whereas the world model and the bridge take logarithms of probabilities, which a
/// flushed value would turn into −∞. It is scoped rather than set once per process so that the
/// actor's inference (in serial mode on the same thread) keeps the default floating-point mode.
/// Rust assumes the default mode, so the scope holds libtorch calls and plain copies only. The
/// mode is per thread: with `learner.threads` > 1, libtorch's worker threads are not switched.
pub struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

#[cfg(target_arch = "x86_64")]
#[allow(deprecated)] // `_mm_{get,set}csr`: see the type's doc for why changing the mode is contained
impl FlushSubnormals {
    /// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6).
    const FTZ_DAZ: u32 = 0x8040;

    /// Starts flushing, until the value is dropped.
    pub fn on() -> FlushSubnormals {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        // SAFETY: reading MXCSR and setting two of its mode bits; no exception is unmasked.
        let saved = unsafe { _mm_getcsr() };
        unsafe { _mm_setcsr(saved | Self::FTZ_DAZ) };
        FlushSubnormals { saved }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(deprecated)]
impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        // SAFETY: restores the value read in `on`.
        unsafe { std::arch::x86_64::_mm_setcsr(self.saved) };
    }
}

#[cfg(not(target_arch = "x86_64"))]
impl FlushSubnormals {
    /// Does nothing on this architecture.
    pub fn on() -> FlushSubnormals {
        FlushSubnormals {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Replay;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_frozen_update_reads_the_ring_as_it_would_a_gathered_sample() {
        for pose in [false, true] {
            the_frozen_update_reads_the_ring_with(
                &RunConfig::load(None, &[format!("dqn.pose_features={pose}")]).unwrap(),
            );
        }
    }

    fn the_frozen_update_reads_the_ring_with(cfg: &RunConfig) {
        assert_eq!(cfg.protocol, Protocol::Frozen);
        let shape = proto::BatchShape {
            num_envs: 2,
            steps: 8,
            view_size: cfg.task.view_size as u8,
            horizon: cfg.task.horizon as u8,
            belief_dim: cfg.belief_dim() as u16,
        };
        let mut b = proto::ExperienceBatch::zeroed(&cfg.run_id, 0, shape);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        b.obs.belief.iter_mut().for_each(|x| *x = rng.random());
        b.obs.reward.iter_mut().for_each(|x| *x = rng.random());
        b.obs.leader.vx.iter_mut().for_each(|x| *x = rng.random_range(-2..3));
        b.obs.flags.fill(obs::flags::BELIEFS);
        b.action.iter_mut().for_each(|a| *a = rng.random_range(0..4));
        let mut replay = Replay::new(64, shape.view_size as usize, shape.horizon as usize, cfg.belief_dim());
        replay.insert_batch(&b.view());
        let pairs = replay.sample_pairs(32, &mut rng);
        // Both updates start from the same DQN weights, loaded from one file: torch's global
        // generator is shared with the tests running beside this one, so a seed would not do.
        let dir = tempfile::tempdir().unwrap();
        let start = dir.path().join("dqn.safetensors");
        let (bytes, _) = Trainers::new(cfg, Device::Cpu).unwrap().export(ModelId::Dqn, 1).unwrap();
        std::fs::write(&start, bytes).unwrap();
        let update = |on_ring: bool| {
            let mut t = Trainers::new(cfg, Device::Cpu).unwrap();
            t.load(ModelId::Dqn, &start).unwrap();
            let stats = if on_ring {
                t.dqn_step_at(replay.rows(), &pairs)
            } else {
                t.dqn_step(&pairs.gather(replay.rows()))
            };
            stats.unwrap().loss
        };
        assert_eq!(update(true), update(false), "pose_features = {}", cfg.dqn.pose_features);
    }

    #[test]
    fn dqn_weights_of_the_other_input_are_refused_naming_both() {
        let small = |pose: bool| {
            let size = ["world_model.hidden=32", "bridge.hidden=16", "dqn.hidden=[16]"].map(String::from);
            RunConfig::load(None, &[&size[..], &[format!("dqn.pose_features={pose}")]].concat()).unwrap()
        };
        let dir = std::env::temp_dir().join(format!("mb-trainer-pose-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("dqn.safetensors");
        let (bytes, _) = Trainers::new(&small(true), Device::Cpu).unwrap().export(ModelId::Dqn, 1).unwrap();
        std::fs::write(&path, bytes).unwrap();
        let mut paper = Trainers::new(&small(false), Device::Cpu).unwrap();
        let e = format!("{:#}", paper.load(ModelId::Dqn, &path).unwrap_err());
        assert!(e.contains("D=136") && e.contains("D=128") && e.contains("dqn.pose_features = false"), "{e}");
        Trainers::new(&small(true), Device::Cpu).unwrap().load(ModelId::Dqn, &path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn flushes_subnormals_only_while_held() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let half = |x: f32| std::hint::black_box(x) / std::hint::black_box(2.0f32);
        assert!(half(tiny).is_subnormal());
        {
            let _flush = FlushSubnormals::on();
            let x = tch::Tensor::from_slice(&[tiny]) / 2.0;
            let flushed = cfg!(target_arch = "x86_64");
            assert_eq!(x.double_value(&[0]) == 0.0, flushed, "libtorch flushes under the guard");
        }
        assert!(half(tiny).is_subnormal(), "the default mode is back");
    }
}
