//! The three learners the learner process runs (SPEC §3–§5): the world model on (o_t, a_t, o_{t+1}),
//! the amortized bridge on (ego view, plan, pose → leader view), and the DQN on belief features.
//! Under the frozen protocol (SPEC §7) the world model and bridge are fixed, so the beliefs the
//! actors computed at decision time are exactly the DQN's input: it reads them from the replay and
//! never recomputes them. Under the joint protocol they would be stale, so the DQN update
//! recomputes them for s and s' with the current models.

use models::belief::{BeliefProvider, Models};
use std::cell::RefCell;
use std::num::NonZeroUsize;

use models::bridge::{BridgeStats, BridgeTrainer};
use models::cache::{BeliefCache, CacheStats};
use models::dqn::{Dqn, DqnBatch, DqnStats};
use models::policy::{Policy, dqn_input, stored_beliefs};
use models::tensors::{ObsTensors, world_model_batch};
use models::weights::{self, WeightsMeta};
use models::world_model::{WorldModelStats, WorldModelTrainer};
use node::{Protocol, RunConfig};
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
            provider: cfg.belief.provider(),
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

    /// What the evaluation's cache has answered (`None` when it is off).
    pub fn eval_cache_stats(&self) -> Option<CacheStats> {
        self.eval_cache.as_ref().map(|c| c.borrow().stats)
    }

    /// One DQN update: on the shipped beliefs under the frozen protocol, on beliefs recomputed
    /// with the current models under the joint one.
    pub fn dqn_step(&mut self, s: &Sample) -> anyhow::Result<DqnStats> {
        let b = s.len() as i64;
        let (obs, next_obs) = if self.cfg.protocol == Protocol::Frozen {
            let stored = |o: &obs::Observations| {
                stored_beliefs(o, self.device).ok_or_else(|| {
                    anyhow::anyhow!(
                        "frozen protocol: a sampled tuple carries no beliefs (the replay admits none)"
                    )
                })
            };
            (dqn_input(&stored(&s.s)?, &s.s), dqn_input(&stored(&s.next)?, &s.next))
        } else {
            let (both, _) = self.policy().features(&s.s.concat(&s.next))?; // [2B, D]: s then s'
            (both.narrow(0, 0, b), both.narrow(0, b, b))
        };
        let batch = DqnBatch {
            obs,
            action: Tensor::from_slice(&s.action).to_kind(Kind::Int64),
            reward: Tensor::from_slice(&s.reward),
            next_obs,
            terminated: Tensor::from_slice(
                &s.terminated.iter().map(|&t| t as u8 as f32).collect::<Vec<f32>>(),
            ),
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
        for (model, file) in
            [(ModelId::WorldModel, crate::phase1::FILES[0]), (ModelId::Bridge, crate::phase1::FILES[1])]
        {
            self.load(model, &dir.join(file))?;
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
        let meta = weights::load_file(vs, path, &arch)?;
        match model {
            ModelId::WorldModel => self.wm.step = meta.step,
            ModelId::Bridge => self.bridge.step = meta.step,
            ModelId::Dqn => self.dqn.update_target(),
        }
        Ok(meta)
    }
}
