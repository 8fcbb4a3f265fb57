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

use proto::Condition;
use tch::{Kind, Tensor};

use crate::bridge::{AmortizedBridge, perspective_shift, reference_rollout};
use crate::tensors::ObsTensors;
use crate::world_model::WorldModel;

/// The condition's belief provider.
pub fn provider(condition: Condition) -> Box<dyn BeliefProvider> {
    match condition {
        Condition::Sb => Box::new(Sb),
        Condition::Perfect => Box::new(Perfect),
        Condition::NoBelief => Box::new(NoBelief),
        Condition::Reference => Box::new(Reference),
    }
}

/// The models a provider may use.
pub struct Models<'a> {
    pub world_model: &'a WorldModel,
    pub bridge: Option<&'a AmortizedBridge>,
}

/// Why a provider could not answer.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ProviderError {
    #[error("the `sb` belief provider needs bridge weights; none are loaded yet")]
    NeedsBridge,
}

/// A way to estimate the leader's belief.
pub trait BeliefProvider: Send + Sync {
    /// The condition it implements.
    fn condition(&self) -> Condition;
    /// b̂_i for the batch: [B, N, K]. Only `perfect` reads the privileged `x.leader`.
    fn estimate(&self, models: &Models, x: &ObsTensors) -> Result<Tensor, ProviderError>;
    /// Whether the estimate is a costly pure function of the follower's view, the plan and the
    /// pose features under fixed weights, so that [`crate::cache::BeliefCache`] may keep it.
    fn cacheable(&self) -> bool {
        false
    }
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
    fn condition(&self) -> Condition {
        Condition::Sb
    }
    fn cacheable(&self) -> bool {
        true
    }
    fn estimate(&self, m: &Models, x: &ObsTensors) -> Result<Tensor, ProviderError> {
        let bridge = m.bridge.ok_or(ProviderError::NeedsBridge)?;
        Ok(perspective_shift(m.world_model, bridge, &x.ego, &x.plan, &x.pose))
    }
}

impl BeliefProvider for Perfect {
    fn condition(&self) -> Condition {
        Condition::Perfect
    }
    fn estimate(&self, m: &Models, x: &ObsTensors) -> Result<Tensor, ProviderError> {
        Ok(tch::no_grad(|| m.world_model.belief(&x.leader)))
    }
}

impl BeliefProvider for NoBelief {
    fn condition(&self) -> Condition {
        Condition::NoBelief
    }
    fn estimate(&self, m: &Models, x: &ObsTensors) -> Result<Tensor, ProviderError> {
        let cfg = &m.world_model.cfg;
        let b = x.ego.size()[0];
        Ok(Tensor::full([b, cfg.n, cfg.k], 1.0 / cfg.k as f64, (Kind::Float, x.ego.device())))
    }
}

impl BeliefProvider for Reference {
    fn condition(&self) -> Condition {
        Condition::Reference
    }
    fn cacheable(&self) -> bool {
        true
    }
    fn estimate(&self, m: &Models, x: &ObsTensors) -> Result<Tensor, ProviderError> {
        Ok(tch::no_grad(|| {
            let b0 = m.world_model.belief(&x.ego);
            reference_rollout(m.world_model, &b0, &x.plan).beliefs.pop().unwrap()
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::{BridgeConfig, BridgeTrainer, Potentials, Rollout};
    use crate::rollouts::Rollouts;
    use crate::weights::{self, WeightsError, WeightsMeta, arch_hash};
    use crate::world_model::{WorldModelConfig, WorldModelTrainer};
    use tch::Device;

    const CPU: Device = Device::Cpu;

    fn wm_config() -> WorldModelConfig {
        WorldModelConfig { hidden: 64, attn_dim: 16, trans_hidden: 32, ..Default::default() }
    }

    fn bridge_config() -> BridgeConfig {
        BridgeConfig { hidden: 32, attn_dim: 16, ..Default::default() }
    }

    /// Ego views, plans, poses and leader views of `b` experience tuples of the default task.
    fn data(b: usize, seed: u64) -> ObsTensors {
        let r = Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 4 * b, seed, 0.5);
        let idx: Vec<usize> = (0..4 * b).step_by(4).collect();
        r.tensors(&idx, CPU)
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// Asserts `p` is a detached [b, 8, 8] batch of per-factor distributions.
    fn assert_beliefs(p: &Tensor, b: i64, what: &str) {
        assert_eq!(p.size(), vec![b, 8, 8], "{what}");
        assert!(!p.requires_grad(), "{what}: a decision-time estimate must not build a graph");
        assert!(p.min().double_value(&[]) >= 0.0, "{what} has negative entries");
        let err = (p.sum_dim_intlist(-1, false, Kind::Float) - 1.0).abs().max().double_value(&[]);
        assert!(err < 1e-5, "{what} does not sum to 1 (off by {err})");
    }

    #[test]
    fn conditions_by_name() {
        for c in Condition::ALL {
            assert_eq!(c.as_str().parse::<Condition>(), Ok(c));
            assert_eq!(provider(c).condition(), c);
            let toml = toml::to_string(&[("c", c)].into_iter().collect::<std::collections::BTreeMap<_, _>>())
                .unwrap();
            assert_eq!(toml.trim(), format!("c = \"{c}\""));
        }
        for bad in ["SB", "exact", ""] {
            let err = bad.parse::<Condition>().unwrap_err();
            let msg = err.to_string();
            assert!(msg.contains(&format!("{bad:?}")), "{msg}");
            for c in Condition::ALL {
                assert!(msg.contains(c.as_str()), "the message should list {c}: {msg}");
            }
        }
        assert!(
            Condition::Sb.needs(proto::ModelId::Bridge)
                && !Condition::Reference.needs(proto::ModelId::Bridge)
        );
        assert!(
            Condition::ALL
                .iter()
                .all(|c| c.needs(proto::ModelId::WorldModel) && c.needs(proto::ModelId::Dqn))
        );
    }

    #[test]
    fn providers_estimate_what_their_condition_says() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(11);
        let wm = WorldModelTrainer::new(&wm_config(), CPU).unwrap();
        let br = BridgeTrainer::new(&bridge_config(), CPU).unwrap();
        let d = data(6, 11);
        let x = &d;
        let models = Models { world_model: &wm.model, bridge: Some(&br.bridge) };
        let est = |c: Condition| provider(c).estimate(&models, x).unwrap();

        let none = est(Condition::NoBelief);
        assert_beliefs(&none, 6, "none");
        assert!(none.equal(&Tensor::full([6, 8, 8], 0.125, (Kind::Float, CPU))), "none is not uniform");

        let perfect = est(Condition::Perfect);
        assert_beliefs(&perfect, 6, "perfect");
        assert!(max_abs(&perfect, &wm.model.belief(&d.leader)) < 1e-7, "perfect is not q(s | leader view)");
        let no_leader = ObsTensors {
            leader: d.leader.zeros_like(),
            ego: d.ego.shallow_clone(),
            plan: d.plan.shallow_clone(),
            pose: d.pose.shallow_clone(),
        };

        let reference = est(Condition::Reference);
        assert_beliefs(&reference, 6, "reference");
        let rollout = reference_rollout(&wm.model, &wm.model.belief(&d.ego), &d.plan);
        assert!(max_abs(&reference, rollout.beliefs.last().unwrap()) < 1e-7, "reference is not b_n");

        let sb = est(Condition::Sb);
        assert_beliefs(&sb, 6, "sb");
        let shifted = perspective_shift(&wm.model, &br.bridge, &d.ego, &d.plan, &d.pose);
        assert!(max_abs(&sb, &shifted) < 1e-7, "sb is not the perspective shift");
        let no_bridge = Models { bridge: None, ..models };
        assert_eq!(Sb.estimate(&no_bridge, x).unwrap_err(), ProviderError::NeedsBridge);
        // only `perfect` reads the leader view
        for c in [Condition::Sb, Condition::NoBelief, Condition::Reference] {
            let got = provider(c).estimate(&models, &no_leader).unwrap();
            assert!(got.equal(&est(c)), "{c} changed without the leader view");
        }
        assert!(!Perfect.estimate(&models, &no_leader).unwrap().equal(&perfect));

        // the conditions differ (the equalities above are not between identical tensors)
        assert!(max_abs(&perfect, &reference) > 1e-3 && max_abs(&sb, &reference) > 1e-6);
    }

    /// Saves `vs` as `model`'s weights bytes for the architecture string `arch`.
    fn save(vs: &tch::nn::VarStore, model: &str, arch: &str) -> Vec<u8> {
        weights::to_bytes(vs, &WeightsMeta::new(model, vs, arch)).unwrap()
    }

    fn potentials(br: &BridgeTrainer, r: &Rollout, d: &ObsTensors) -> Potentials {
        tch::no_grad(|| br.bridge.forward(r, &d.plan, &d.pose))
    }

    /// Whether two sets of potentials are bitwise equal.
    fn same_potentials(a: &Potentials, b: &Potentials) -> bool {
        a.log_psi.equal(&b.log_psi)
            && a.log_phi.equal(&b.log_phi)
            && a.gate.equal(&b.gate)
            && a.time_attention.equal(&b.time_attention)
    }

    #[test]
    fn weights_round_trip_for_world_model_and_bridge() {
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(12);
        let (wcfg, bcfg) = (wm_config(), bridge_config());
        let d = data(5, 12);

        // world model: a fresh model believes otherwise until it loads the bytes
        let src = WorldModelTrainer::new(&wcfg, CPU).unwrap();
        let wm_bytes = save(&src.vs, "world_model", &wcfg.arch());
        let mut dst = WorldModelTrainer::new(&wcfg, CPU).unwrap();
        let (b_src, b_dst) = tch::no_grad(|| (src.model.belief(&d.ego), dst.model.belief(&d.ego)));
        assert!(!b_src.equal(&b_dst));
        let arch = arch_hash(&dst.vs, &wcfg.arch());
        let meta = weights::from_bytes(&mut dst.vs, &wm_bytes, &arch).unwrap();
        assert_eq!(meta.model, "world_model");
        let b_dst = tch::no_grad(|| dst.model.belief(&d.ego));
        assert!(b_src.equal(&b_dst), "beliefs differ after loading the world model's weights");
        let (k_src, k_dst) = tch::no_grad(|| {
            let a = d.plan.select(1, 0);
            (src.model.transition.kernels(&b_src, &a), dst.model.transition.kernels(&b_src, &a))
        });
        assert!(k_src.equal(&k_dst), "transition kernels differ after loading");

        // bridge: identical potentials after loading
        let rollout = tch::no_grad(|| reference_rollout(&src.model, &b_src, &d.plan));
        let bsrc = BridgeTrainer::new(&bcfg, CPU).unwrap();
        let br_bytes = save(&bsrc.vs, "bridge", &bcfg.arch());
        let mut bdst = BridgeTrainer::new(&bcfg, CPU).unwrap();
        let before = potentials(&bdst, &rollout, &d);
        assert!(!same_potentials(&potentials(&bsrc, &rollout, &d), &before), "two fresh bridges agree");
        let arch = arch_hash(&bdst.vs, &bcfg.arch());
        weights::from_bytes(&mut bdst.vs, &br_bytes, &arch).unwrap();
        let loaded = potentials(&bdst, &rollout, &d);
        assert!(
            same_potentials(&potentials(&bsrc, &rollout, &d), &loaded),
            "potentials differ after loading"
        );

        // wrong bytes are clear errors and leave the receiver as it was
        let mut other = BridgeTrainer::new(&bcfg, CPU).unwrap();
        let before = potentials(&other, &rollout, &d);
        let arch = arch_hash(&other.vs, &bcfg.arch());
        match weights::from_bytes(&mut other.vs, &wm_bytes, &arch) {
            Err(e @ WeightsError::ArchMismatch { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains("world_model") && msg.contains("architecture"), "{msg}");
            }
            r => panic!("world-model bytes loaded into a bridge: {:?}", r.map(|m| m.model)),
        }
        assert!(
            same_potentials(&potentials(&other, &rollout, &d), &before),
            "a rejected load changed the bridge"
        );
        // a bridge with the same variables but another α is another architecture
        let alpha = BridgeConfig { alpha: 2.0, ..bcfg.clone() };
        let mut other = BridgeTrainer::new(&alpha, CPU).unwrap();
        let arch = arch_hash(&other.vs, &alpha.arch());
        assert!(matches!(
            weights::from_bytes(&mut other.vs, &br_bytes, &arch),
            Err(WeightsError::ArchMismatch { .. })
        ));
        // a world model of another width
        let wide = WorldModelConfig { hidden: 32, ..wcfg.clone() };
        let mut other = WorldModelTrainer::new(&wide, CPU).unwrap();
        let before = tch::no_grad(|| other.model.belief(&d.ego));
        let arch = arch_hash(&other.vs, &wide.arch());
        assert!(matches!(
            weights::from_bytes(&mut other.vs, &wm_bytes, &arch),
            Err(WeightsError::ArchMismatch { .. })
        ));
        assert!(tch::no_grad(|| other.model.belief(&d.ego)).equal(&before));
    }
}
