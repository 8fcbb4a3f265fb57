//! Belief providers: the four conditions of the paper (SPEC §4). Each takes a batch of actor
//! observations and returns a batch of (N, K) beliefs b̂_i about the leader.
//!
//! * `sb`: the amortized Schrödinger bridge Φ_SB (ours);
//! * `perfect`: q(s | leader_image), privileged — the upper baseline;
//! * `none`: uniform, no perspective-taking;
//! * `reference`: the reference rollout b_n, the local model without the bridge.
//!
//! The exact bridge is no provider: it needs the unknown b_n. It teaches the amortized bridge and
//! is its latency anchor.

use tch::{Kind, Tensor};

use crate::bridge::{AmortizedBridge, perspective_shift, reference_rollout};
use crate::world_model::WorldModel;

/// One batch of what an actor has at decision time (plus the privileged leader view, which only
/// `perfect` reads).
pub struct PerspectiveInput<'a> {
    /// [B, vs, vs] follower view ids.
    pub ego: &'a Tensor,
    /// [B, n] planned actions for the leader.
    pub plan: &'a Tensor,
    /// [B, POSE_DIM] relative-pose features.
    pub pose: &'a Tensor,
    /// [B, vs, vs] leader view ids, when available (privileged).
    pub leader: Option<&'a Tensor>,
}

/// The models a provider may use.
pub struct Models<'a> {
    pub world_model: &'a WorldModel,
    pub bridge: Option<&'a AmortizedBridge>,
}

/// Why a provider could not answer.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ProviderError {
    #[error("the `{0}` belief provider needs the privileged leader view, which this batch lacks")]
    NeedsLeaderView(&'static str),
    #[error("the `sb` belief provider needs bridge weights; none are loaded yet")]
    NeedsBridge,
    #[error("unknown belief provider {0:?}: use sb, perfect, none or reference")]
    Unknown(String),
}

/// A way to estimate the leader's belief.
pub trait BeliefProvider: Send + Sync {
    /// The condition's name (`sb`, `perfect`, `none`, `reference`).
    fn name(&self) -> &'static str;
    /// b̂_i for the batch: [B, N, K].
    fn estimate(&self, models: &Models, input: &PerspectiveInput) -> Result<Tensor, ProviderError>;
}

/// Φ_SB.
pub struct Sb;
/// q(s | leader_image).
pub struct Perfect;
/// Uniform.
pub struct NoBelief;
/// The reference rollout b_n.
pub struct Reference;

impl BeliefProvider for Sb {
    fn name(&self) -> &'static str {
        "sb"
    }
    fn estimate(&self, m: &Models, x: &PerspectiveInput) -> Result<Tensor, ProviderError> {
        let bridge = m.bridge.ok_or(ProviderError::NeedsBridge)?;
        Ok(perspective_shift(m.world_model, bridge, x.ego, x.plan, x.pose))
    }
}

impl BeliefProvider for Perfect {
    fn name(&self) -> &'static str {
        "perfect"
    }
    fn estimate(&self, m: &Models, x: &PerspectiveInput) -> Result<Tensor, ProviderError> {
        let leader = x.leader.ok_or(ProviderError::NeedsLeaderView("perfect"))?;
        Ok(tch::no_grad(|| m.world_model.belief(leader)))
    }
}

impl BeliefProvider for NoBelief {
    fn name(&self) -> &'static str {
        "none"
    }
    fn estimate(&self, m: &Models, x: &PerspectiveInput) -> Result<Tensor, ProviderError> {
        let cfg = &m.world_model.cfg;
        let b = x.ego.size()[0];
        Ok(Tensor::full([b, cfg.n, cfg.k], 1.0 / cfg.k as f64, (Kind::Float, x.ego.device())))
    }
}

impl BeliefProvider for Reference {
    fn name(&self) -> &'static str {
        "reference"
    }
    fn estimate(&self, m: &Models, x: &PerspectiveInput) -> Result<Tensor, ProviderError> {
        Ok(tch::no_grad(|| {
            let b0 = m.world_model.belief(x.ego);
            reference_rollout(m.world_model, &b0, x.plan).beliefs.pop().unwrap()
        }))
    }
}

/// The provider called `name`.
pub fn provider(name: &str) -> Result<Box<dyn BeliefProvider>, ProviderError> {
    match name {
        "sb" => Ok(Box::new(Sb)),
        "perfect" => Ok(Box::new(Perfect)),
        "none" => Ok(Box::new(NoBelief)),
        "reference" => Ok(Box::new(Reference)),
        other => Err(ProviderError::Unknown(other.to_string())),
    }
}
