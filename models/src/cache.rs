//! A bounded cache of perspective shifts (issue 9, decision-time speed). With frozen models the
//! `sb` and `reference` estimates are pure functions of what the actor observes: the follower's
//! view (object ids), the local planner's actions and the leader's relative pose features. A
//! gridworld revisits the same (view, plan, pose) often, across episodes and across every greedy
//! evaluation on the same held-out seeds, so the actor keeps the last `capacity` answers and runs
//! the operator only on the rows it has not seen.
//!
//! The key is the exact input bytes, not a hash of them, so a hit returns the same b̂ the operator
//! gives those inputs (up to the rounding of a different batch size) and never another row's.
//! The cache belongs to one pair of (world model, bridge) versions: [`BeliefCache::sync`] empties
//! it when either changes, which under the frozen protocol never happens after the first load.

use std::num::NonZeroUsize;

use lru::LruCache;
use obs::Observations;
use tch::{Device, Kind, Tensor};

use crate::belief::{BeliefProvider, Models, ProviderError};
use crate::tensors::{ObsTensors, pose_row};

/// What the cache has answered since it was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Rows answered from the cache, or from another row of the same batch with the same input.
    pub hits: u64,
    /// Rows the operator computed (and the cache then kept): one per distinct new input.
    pub misses: u64,
    /// Times [`BeliefCache::sync`] emptied it for new weights.
    pub clears: u64,
}

impl CacheStats {
    /// hits / (hits + misses); 0 before any lookup.
    pub fn hit_rate(&self) -> f64 {
        let all = self.hits + self.misses;
        if all == 0 { 0.0 } else { self.hits as f64 / all as f64 }
    }
}

/// The last `capacity` b̂ rows, keyed by their inputs.
pub struct BeliefCache {
    map: LruCache<Box<[u8]>, Box<[f32]>>,
    /// (world model, bridge) versions the entries were computed with.
    versions: Option<(u64, u64)>,
    pub stats: CacheStats,
}

impl std::fmt::Debug for BeliefCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BeliefCache")
            .field("len", &self.map.len())
            .field("capacity", &self.map.cap())
            .field("versions", &self.versions)
            .field("stats", &self.stats)
            .finish()
    }
}

impl BeliefCache {
    /// A cache of at most `capacity` rows (each holds N·K f32 and about 70 key bytes).
    pub fn new(capacity: NonZeroUsize) -> BeliefCache {
        BeliefCache { map: LruCache::new(capacity), versions: None, stats: CacheStats::default() }
    }

    /// Rows held now.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether it holds no row.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Declares the (world model, bridge) versions the next lookups use; entries from other
    /// versions are dropped.
    pub fn sync(&mut self, world_model: u64, bridge: u64) {
        let now = Some((world_model, bridge));
        if self.versions != now {
            if !self.map.is_empty() {
                self.stats.clears += 1;
            }
            self.map.clear();
            self.versions = now;
        }
    }

    /// `provider`'s estimate for every row of `obs` ([B, N, K] f32 on `x`'s device, as
    /// [`BeliefProvider::estimate`]), computing only the rows not held. `x` must be `obs` as
    /// tensors. Providers that are not [`BeliefProvider::cacheable`] are called directly.
    pub fn estimate(
        &mut self,
        provider: &dyn BeliefProvider,
        models: &Models,
        obs: &Observations,
        x: &ObsTensors,
    ) -> Result<Tensor, ProviderError> {
        if !provider.cacheable() {
            return provider.estimate(models, x);
        }
        let cfg = &models.world_model.cfg;
        let (b, nk) = (obs.len(), (cfg.n * cfg.k) as usize);
        let mut keys: Vec<Box<[u8]>> = (0..b).map(|i| key(obs, i)).collect();
        let mut out = vec![0f32; b * nk];
        // rows not held, each distinct input once: (row to compute, rows that share its input)
        let mut missing: Vec<(usize, Vec<usize>)> = Vec::new();
        let mut first: std::collections::HashMap<&[u8], usize> = std::collections::HashMap::new();
        for (i, k) in keys.iter().enumerate() {
            if let Some(row) = self.map.get(k) {
                out[i * nk..(i + 1) * nk].copy_from_slice(row);
                self.stats.hits += 1;
            } else if let Some(&m) = first.get(&**k) {
                missing[m].1.push(i);
                self.stats.hits += 1;
            } else {
                first.insert(k, missing.len());
                missing.push((i, Vec::new()));
                self.stats.misses += 1;
            }
        }
        if !missing.is_empty() {
            let device = x.ego.device();
            let rows = if missing.len() == b {
                x.shallow_clone()
            } else {
                let index: Vec<i64> = missing.iter().map(|&(i, _)| i as i64).collect();
                x.rows(&Tensor::from_slice(&index).to_device(device))
            };
            let fresh = provider.estimate(models, &rows)?.to_kind(Kind::Float).to_device(Device::Cpu);
            let fresh = Vec::<f32>::try_from(fresh.flatten(0, -1)).expect("an estimate is a float tensor");
            for (j, (i, same)) in missing.iter().enumerate() {
                let row = &fresh[j * nk..(j + 1) * nk];
                for &r in std::iter::once(i).chain(same) {
                    out[r * nk..(r + 1) * nk].copy_from_slice(row);
                }
                self.map.put(std::mem::take(&mut keys[*i]), row.into());
            }
        }
        Ok(Tensor::from_slice(&out).view([b as i64, cfg.n, cfg.k]).to_device(x.ego.device()))
    }
}

/// Everything a cacheable provider reads of row `i`: the follower's view ids, the plan, and the
/// pose features ([`pose_row`], the very values the provider's pose tensor holds).
fn key(obs: &Observations, i: usize) -> Box<[u8]> {
    let (cells, h) = (obs.view_size as usize * obs.view_size as usize, obs.horizon as usize);
    let image = &obs.ego_image[i * cells * 3..(i + 1) * cells * 3];
    let plan = &obs.plan[i * h..(i + 1) * h];
    let pose = pose_row(obs, i);
    let mut k = Vec::with_capacity(cells + plan.len() + 4 * pose.len());
    k.extend(image.chunks_exact(3).map(|cell| cell[0]));
    k.extend_from_slice(plan);
    k.extend(pose.iter().flat_map(|x| x.to_le_bytes()));
    k.into_boxed_slice()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::{Models, provider};
    use crate::bridge::{BridgeConfig, BridgeTrainer};
    use crate::world_model::{WorldModelConfig, WorldModelTrainer};
    use gridworld::task::{BatchEnv, BatchObs, PersonFollowingConfig};
    use proto::Condition;

    /// The observations of `b` default environments after `steps` steps of fixed actions.
    fn observations(b: usize, steps: usize) -> Observations {
        let task = PersonFollowingConfig::default();
        let mut env = BatchEnv::new(task, b, 5).unwrap();
        let mut obs = BatchObs::new(&task, b);
        env.observe(&mut obs);
        for t in 0..steps {
            let actions: Vec<u8> = (0..b).map(|i| ((i + t) % 4) as u8).collect();
            env.step(&actions, &mut obs).unwrap();
        }
        obs.obs.clone()
    }

    #[test]
    fn answers_what_the_operator_answers_and_computes_each_input_once() {
        tch::manual_seed(3);
        let wm_cfg = WorldModelConfig { hidden: 64, attn_dim: 16, trans_hidden: 32, ..Default::default() };
        let wm = WorldModelTrainer::new(&wm_cfg, Device::Cpu).unwrap();
        let br =
            BridgeTrainer::new(&BridgeConfig { hidden: 32, attn_dim: 16, ..Default::default() }, Device::Cpu)
                .unwrap();
        let models = Models { world_model: &wm.model, bridge: Some(&br.bridge) };
        let first = observations(6, 3);
        let both = first.concat(&first); // rows 6..12 repeat rows 0..6
        let x = ObsTensors::new(&both, Device::Cpu);
        for c in [Condition::Sb, Condition::Reference] {
            let provider = provider(c);
            let direct = provider.estimate(&models, &x).unwrap();
            let mut cache = BeliefCache::new(NonZeroUsize::new(64).unwrap());
            cache.sync(1, 1);
            let got = cache.estimate(&*provider, &models, &both, &x).unwrap();
            assert_eq!(got.size(), vec![12, 8, 8]);
            let err = (&got - &direct).abs().max().double_value(&[]);
            assert!(err < 1e-6, "{c}: cached estimate differs from the operator's by {err}");
            let distinct =
                (0..6).map(|i| key(&first, i)).collect::<std::collections::HashSet<_>>().len() as u64;
            assert_eq!(cache.stats, CacheStats { hits: 12 - distinct, misses: distinct, clears: 0 }, "{c}");
            // the same rows again: all hits, same values
            let again = cache.estimate(&*provider, &models, &both, &x).unwrap();
            assert!(again.equal(&got), "{c}: a hit returned other values");
            assert_eq!(cache.stats.hits, 24 - distinct);
            // a row that differs only in the leader's relative pose is another input
            let mut moved = first.clone();
            moved.leader.vx[0] += 1;
            let xm = ObsTensors::new(&moved, Device::Cpu);
            let _ = cache.estimate(&*provider, &models, &moved, &xm).unwrap();
            assert_eq!(cache.stats.misses, distinct + 1, "{c}: a moved leader was answered from the cache");
            // new weights empty it
            cache.sync(2, 1);
            assert!(cache.is_empty() && cache.stats.clears == 1, "{c}");
        }
        // providers that are cheap or read the leader's view go straight through
        let perfect = provider(Condition::Perfect);
        let mut cache = BeliefCache::new(NonZeroUsize::new(64).unwrap());
        let got = cache.estimate(&*perfect, &models, &both, &x).unwrap();
        assert!(got.equal(&perfect.estimate(&models, &x).unwrap()) && cache.is_empty());
        assert_eq!(cache.stats, CacheStats::default());
    }

    #[test]
    fn keeps_at_most_its_capacity() {
        tch::manual_seed(4);
        let wm_cfg = WorldModelConfig { hidden: 64, attn_dim: 16, trans_hidden: 32, ..Default::default() };
        let wm = WorldModelTrainer::new(&wm_cfg, Device::Cpu).unwrap();
        let models = Models { world_model: &wm.model, bridge: None };
        let obs = observations(16, 2);
        let x = ObsTensors::new(&obs, Device::Cpu);
        let mut cache = BeliefCache::new(NonZeroUsize::new(4).unwrap());
        let got = cache.estimate(&*provider(Condition::Reference), &models, &obs, &x).unwrap();
        assert_eq!(got.size(), vec![16, 8, 8]);
        assert_eq!(cache.len(), 4);
    }
}
