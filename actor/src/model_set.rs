//! The actor's inference copies of the three models, and how weights reach them.
//!
//! Only the learner writes weights (ARCHITECTURE invariant); an actor only loads them. Each model
//! has its own version: the learner broadcasts all three together, but a late actor may get them
//! one by one from the latest-weights query, and acts only once all the models its belief
//! condition needs are loaded (uniformly random until then).

use models::bridge::{AmortizedBridge, BridgeConfig};
use models::dqn::{Dqn, DqnConfig};
use models::weights::{self, WeightsError, WeightsMeta};
use models::world_model::{WorldModel, WorldModelConfig};
use proto::{WeightVersions, WeightsMessage};
use tch::{Device, nn};

/// Why a weights message was not applied.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    #[error("weights for unknown model {0:?}")]
    UnknownModel(String),
    #[error(
        "{model} weights have architecture {got}, this actor runs {want}: is the actor's config the run's?"
    )]
    Arch { model: String, got: String, want: String },
    #[error("{model} version {got} is older than the loaded {have}; ignored")]
    Stale { model: String, got: u64, have: u64 },
    #[error(transparent)]
    Weights(#[from] WeightsError),
}

impl ApplyError {
    /// Bounded metric label.
    pub fn reason(&self) -> &'static str {
        match self {
            ApplyError::UnknownModel(_) => "unknown_model",
            ApplyError::Arch { .. } => "arch_mismatch",
            ApplyError::Stale { .. } => "stale",
            ApplyError::Weights(_) => "bad_weights",
        }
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
    arch: [String; 3],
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
        let arch = [
            weights::arch_hash(&wm_vs, &wm_cfg.arch()),
            weights::arch_hash(&bridge_vs, &bridge_cfg.arch()),
            weights::arch_hash(dqn.online_vs(), &dqn_cfg.arch()),
        ];
        Ok(ModelSet { wm_vs, wm, bridge_vs, bridge, dqn, versions: WeightVersions::default(), arch })
    }

    /// Architecture hash of `model` (as in the weights metadata).
    pub fn arch_hash(&self, model: &str) -> Option<&str> {
        proto::MODELS.iter().position(|m| *m == model).map(|i| self.arch[i].as_str())
    }

    /// Whether the models that condition `belief` needs have weights.
    pub fn ready(&self, belief: &str) -> bool {
        self.versions.world_model > 0 && self.versions.dqn > 0 && (belief != "sb" || self.versions.bridge > 0)
    }

    /// Loads `msg` into its model (all-or-nothing: on error the model is unchanged).
    pub fn apply(&mut self, msg: &WeightsMessage) -> Result<WeightsMeta, ApplyError> {
        let want = self.arch_hash(&msg.model).ok_or_else(|| ApplyError::UnknownModel(msg.model.clone()))?;
        if msg.arch_hash != want {
            return Err(ApplyError::Arch {
                model: msg.model.clone(),
                got: msg.arch_hash.clone(),
                want: want.into(),
            });
        }
        let want = want.to_string();
        let (vs, have) = match msg.model.as_str() {
            "world_model" => (&mut self.wm_vs, &mut self.versions.world_model),
            "bridge" => (&mut self.bridge_vs, &mut self.versions.bridge),
            _ => (self.dqn.online_vs_mut(), &mut self.versions.dqn),
        };
        if msg.version < *have {
            return Err(ApplyError::Stale { model: msg.model.clone(), got: msg.version, have: *have });
        }
        let meta = weights::from_bytes(vs, &msg.safetensors, &want)?;
        *have = msg.version;
        Ok(meta)
    }
}
