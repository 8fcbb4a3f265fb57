//! The actor's inference copies of the three models, and how weights reach them.
//!
//! Only the learner writes weights (ARCHITECTURE invariant); an actor only loads them. Each model
//! has its own version: the learner broadcasts all three together, but a late actor may get them
//! one by one from the latest-weights query, and acts only once all the models its belief
//! condition needs are loaded (uniformly random until then).

use models::belief::Models;
use models::bridge::{AmortizedBridge, BridgeConfig};
use models::dqn::{Dqn, DqnConfig};
use models::weights::{self, WeightsError, WeightsMeta};
use models::world_model::{WorldModel, WorldModelConfig};
use proto::Condition;
use proto::{ModelId, PerModel, WeightVersions, WeightsMessage};
use tch::{Device, nn};

/// Why a weights message was not applied.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    #[error(
        "{model} weights have architecture {got}, this actor runs {want}: is the actor's config the run's?"
    )]
    Arch { model: ModelId, got: String, want: String },
    #[error("{model} version {got} is older than the loaded {have}; ignored")]
    Stale { model: ModelId, got: u64, have: u64 },
    #[error(transparent)]
    Weights(#[from] WeightsError),
}

impl ApplyError {
    /// Every label [`ApplyError::reason`] gives.
    pub const REASONS: [&'static str; 3] = ["arch_mismatch", "stale", "bad_weights"];

    /// Bounded metric label (one of [`ApplyError::REASONS`]).
    pub fn reason(&self) -> &'static str {
        Self::REASONS[match self {
            ApplyError::Arch { .. } => 0,
            ApplyError::Stale { .. } => 1,
            ApplyError::Weights(_) => 2,
        }]
    }
}

/// World model, bridge and Q-network with their variable stores.
pub struct ModelSet {
    pub wm_vs: nn::VarStore,
    pub wm: WorldModel,
    pub bridge_vs: nn::VarStore,
    pub bridge: AmortizedBridge,
    pub dqn: Dqn,
    pub versions: WeightVersions,
    /// Learner updates behind the loaded DQN weights (0: untrained, the actor explores uniformly).
    pub dqn_updates: u64,
    arch: PerModel<String>,
}

impl ModelSet {
    /// Fresh (untrained) models; their versions are 0 until weights arrive.
    pub fn new(
        wm_cfg: &WorldModelConfig,
        bridge_cfg: &BridgeConfig,
        dqn_cfg: &DqnConfig,
        device: Device,
    ) -> Result<ModelSet, tch::TchError> {
        let wm_vs = nn::VarStore::new(device);
        let wm = WorldModel::new(&wm_vs.root(), wm_cfg);
        let bridge_vs = nn::VarStore::new(device);
        let bridge = AmortizedBridge::new(&bridge_vs.root(), bridge_cfg);
        let dqn = Dqn::new(dqn_cfg.clone(), device)?;
        let arch = PerModel::from_fn(|m| match m {
            ModelId::WorldModel => weights::arch_hash(&wm_vs, &wm_cfg.arch()),
            ModelId::Bridge => weights::arch_hash(&bridge_vs, &bridge_cfg.arch()),
            ModelId::Dqn => weights::arch_hash(dqn.online_vs(), &dqn_cfg.arch()),
        });
        let versions = WeightVersions::default();
        Ok(ModelSet { wm_vs, wm, bridge_vs, bridge, dqn, versions, dqn_updates: 0, arch })
    }

    /// Architecture hash of `model` (as in the weights metadata).
    pub fn arch_hash(&self, model: ModelId) -> &str {
        &self.arch[model]
    }

    /// Whether every model `condition` needs has weights.
    pub fn ready(&self, condition: Condition) -> bool {
        self.beliefs_ready(condition) && self.versions[ModelId::Dqn] > 0
    }

    /// Whether the beliefs of `condition` can be computed: every model it needs but the DQN has
    /// weights.
    pub fn beliefs_ready(&self, condition: Condition) -> bool {
        ModelId::ALL.into_iter().all(|m| m == ModelId::Dqn || !condition.needs(m) || self.versions[m] > 0)
    }

    /// The world model and bridge, as a belief provider reads them.
    pub fn models(&self) -> Models<'_> {
        Models { world_model: &self.wm, bridge: Some(&self.bridge) }
    }

    /// Loads `msg` into its model (all-or-nothing: on error the model is unchanged).
    pub fn apply(&mut self, msg: &WeightsMessage) -> Result<WeightsMeta, ApplyError> {
        let model = msg.model;
        let want = self.arch[model].clone();
        if msg.arch_hash != want {
            return Err(ApplyError::Arch { model, got: msg.arch_hash.clone(), want });
        }
        let have = &mut self.versions[model];
        let vs = match model {
            ModelId::WorldModel => &mut self.wm_vs,
            ModelId::Bridge => &mut self.bridge_vs,
            ModelId::Dqn => self.dqn.online_vs_mut(),
        };
        if msg.version < *have {
            return Err(ApplyError::Stale { model, got: msg.version, have: *have });
        }
        let meta = weights::from_bytes(vs, &msg.safetensors, &want)?;
        *have = msg.version;
        if model == ModelId::Dqn {
            self.dqn_updates = msg.step;
        }
        Ok(meta)
    }
}
