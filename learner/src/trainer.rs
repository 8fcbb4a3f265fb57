//! The three learners the learner process runs (SPEC §3–§5): the world model on (o_t, a_t, o_{t+1}),
//! the amortized bridge on (ego view, plan, pose → leader view), and the DQN on belief features that
//! the *current* world model and bridge compute for s and s' (features are never stored: they go
//! stale as the models learn).

use models::belief::{self, BeliefProvider, Models};
use models::bridge::{BridgeBatch, BridgeStats, BridgeTrainer, pose_features};
use models::dqn::{Dqn, DqnBatch, DqnStats};
use models::weights::{self, WeightsMeta};
use models::world_model::{ObsBatch, WorldModelStats, WorldModelTrainer};
use node::RunConfig;
use proto::{SCHEMA_VERSION, WeightsMessage};
use tch::{Device, Kind, Tensor, nn};

use actor::inference::policy_features;

use crate::replay::{Sample, Side};

/// World model, bridge and DQN with their optimisers.
pub struct Trainers {
    pub wm: WorldModelTrainer,
    pub bridge: BridgeTrainer,
    pub dqn: Dqn,
    provider: Box<dyn BeliefProvider>,
    cfg: RunConfig,
    pub device: Device,
}

impl Trainers {
    pub fn new(cfg: &RunConfig, device: Device) -> anyhow::Result<Trainers> {
        Ok(Trainers {
            wm: WorldModelTrainer::new(&cfg.world_model, device)?,
            bridge: BridgeTrainer::new(&cfg.bridge, device)?,
            dqn: Dqn::new(cfg.dqn.clone(), device)?,
            provider: belief::provider(&cfg.belief)?,
            cfg: cfg.clone(),
            device,
        })
    }

    fn ids(&self, v: &[u8], b: usize) -> Tensor {
        let vs = self.cfg.task.view_size as i64;
        Tensor::from_slice(v).view([b as i64, vs, vs]).to_kind(Kind::Int64).to_device(self.device)
    }

    /// One world-model update.
    pub fn wm_step(&mut self, s: &Sample) -> WorldModelStats {
        let b = s.action.len();
        let batch = ObsBatch {
            obs: self.ids(&s.s.ego, b),
            action: Tensor::from_slice(&s.action).to_kind(Kind::Int64).to_device(self.device),
            next_obs: self.ids(&s.next.ego, b),
        };
        self.wm.train_step(&batch)
    }

    /// One bridge update on the s side of the sample.
    pub fn bridge_step(&mut self, s: &Sample) -> BridgeStats {
        let b = s.action.len();
        let side = &s.s;
        let h = self.cfg.task.horizon as i64;
        let batch = BridgeBatch {
            ego: self.ids(&side.ego, b),
            leader: self.ids(&side.leader, b),
            plan: Tensor::from_slice(&side.plan)
                .view([b as i64, h])
                .to_kind(Kind::Int64)
                .to_device(self.device),
            pose: pose_features(
                &side.vx,
                &side.vy,
                &side.heading,
                &side.visible,
                &side.age,
                self.cfg.task.view_size,
            )
            .to_device(self.device),
        };
        self.bridge.train_step(&self.wm.model, &batch)
    }

    /// Belief features of one side under the current models.
    pub fn features(&self, side: &Side, b: usize) -> anyhow::Result<Tensor> {
        let m = Models { world_model: &self.wm.model, bridge: Some(&self.bridge.bridge) };
        let x = side.slices(b, self.cfg.task.view_size, self.cfg.task.horizon);
        Ok(policy_features(&m, &*self.provider, &x, self.cfg.actor.age_cap, self.device)?.0)
    }

    /// One DQN update.
    pub fn dqn_step(&mut self, s: &Sample) -> anyhow::Result<DqnStats> {
        let b = s.action.len();
        let both = self.features(&Side::concat(&s.s, &s.next), 2 * b)?; // [2B, D]: s then s'
        let batch = DqnBatch {
            obs: both.narrow(0, 0, b as i64),
            action: Tensor::from_slice(&s.action).to_kind(Kind::Int64),
            reward: Tensor::from_slice(&s.reward),
            next_obs: both.narrow(0, b as i64, b as i64),
            terminated: Tensor::from_slice(
                &s.terminated.iter().map(|&t| t as u8 as f32).collect::<Vec<f32>>(),
            ),
            discount: None,
            weights: None,
        };
        Ok(self.dqn.train_step(&batch))
    }

    fn model(&self, model: &str) -> (&nn::VarStore, String, u64) {
        match model {
            "world_model" => (&self.wm.vs, self.cfg.world_model.arch(), self.wm.step),
            "bridge" => (&self.bridge.vs, self.cfg.bridge.arch(), self.bridge.step),
            _ => (self.dqn.online_vs(), self.cfg.dqn.arch(), self.dqn.updates()),
        }
    }

    /// Safetensors bytes of `model` at `version`.
    pub fn export(&self, model: &str, version: u64) -> anyhow::Result<(Vec<u8>, WeightsMeta)> {
        let (vs, arch, step) = self.model(model);
        let mut meta = WeightsMeta::new(model, vs, &arch);
        meta.version = version;
        meta.step = step;
        meta.config = Some(arch);
        Ok((weights::to_bytes(vs, &meta)?, meta))
    }

    /// The weights message of `model` at `version`.
    pub fn message(&self, model: &str, version: u64) -> anyhow::Result<WeightsMessage> {
        let (bytes, meta) = self.export(model, version)?;
        Ok(WeightsMessage {
            schema: SCHEMA_VERSION,
            run_id: self.cfg.run_id.clone(),
            model: model.into(),
            version,
            step: meta.step,
            arch_hash: meta.arch,
            safetensors: bytes,
        })
    }

    /// Loads checkpointed weights of `model` (the DQN's target is re-synced to its online net).
    pub fn load(&mut self, model: &str, path: &std::path::Path) -> anyhow::Result<WeightsMeta> {
        let (arch_string, vs) = match model {
            "world_model" => (self.cfg.world_model.arch(), &mut self.wm.vs),
            "bridge" => (self.cfg.bridge.arch(), &mut self.bridge.vs),
            _ => (self.cfg.dqn.arch(), self.dqn.online_vs_mut()),
        };
        let arch = weights::arch_hash(vs, &arch_string);
        let meta = weights::load_file(vs, path, &arch)?;
        match model {
            "world_model" => self.wm.step = meta.step,
            "bridge" => self.bridge.step = meta.step,
            _ => self.dqn.update_target(),
        }
        Ok(meta)
    }
}
