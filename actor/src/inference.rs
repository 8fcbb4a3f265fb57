//! The policy's input, built the same way at decision time (actor) and in training (learner):
//! b_0 = q(s | ego view), b̂ from the run's belief provider, then the DQN features of SPEC §5.

use std::time::{Duration, Instant};

use models::belief::{BeliefProvider, Models, PerspectiveInput, ProviderError};
use models::bridge::pose_features;
use models::dqn::belief_features;
use tch::{Device, Kind, Tensor};

/// A batch of observations in plain arrays: what an actor has (plus the privileged leader view,
/// read only by the `perfect` condition). Images are object ids, `[B, vs, vs]` row-major.
pub struct ObsSlices<'a> {
    pub batch: usize,
    pub view_size: usize,
    pub horizon: usize,
    pub ego_ids: &'a [u8],
    pub leader_ids: &'a [u8],
    /// `[B, H]` planned actions.
    pub plan: &'a [u8],
    pub vx: &'a [i16],
    pub vy: &'a [i16],
    pub heading: &'a [u8],
    pub visible: &'a [bool],
    pub age: &'a [u16],
}

impl<'a> ObsSlices<'a> {
    /// The arrays of a batched environment step, with the views' object ids already extracted.
    pub fn of_batch(obs: &'a gridworld::task::BatchObs, ego_ids: &'a [u8], leader_ids: &'a [u8]) -> Self {
        ObsSlices {
            batch: obs.num_envs,
            view_size: obs.view_size,
            horizon: obs.horizon,
            ego_ids,
            leader_ids,
            plan: &obs.plan,
            vx: &obs.leader_vx,
            vy: &obs.leader_vy,
            heading: &obs.leader_heading,
            visible: &obs.leader_visible,
            age: &obs.leader_age,
        }
    }
}

/// Features [B, 2NK + 6] and the time the perspective shift took.
pub fn policy_features(
    models: &Models,
    provider: &dyn BeliefProvider,
    x: &ObsSlices,
    age_cap: f64,
    device: Device,
) -> Result<(Tensor, Duration), ProviderError> {
    tch::no_grad(|| {
        let (b, vs, h) = (x.batch as i64, x.view_size as i64, x.horizon as i64);
        let ids = |v: &[u8]| Tensor::from_slice(v).view([b, vs, vs]).to_kind(Kind::Int64).to_device(device);
        let ego = ids(x.ego_ids); // [B, vs, vs]
        let leader = ids(x.leader_ids); // [B, vs, vs]
        let plan = Tensor::from_slice(x.plan).view([b, h]).to_kind(Kind::Int64).to_device(device); // [B, H]
        let pose = pose_features(x.vx, x.vy, x.heading, x.visible, x.age, x.view_size).to_device(device); // [B, 8]
        let b0 = models.world_model.belief(&ego); // [B, N, K]
        let t0 = Instant::now();
        let input = PerspectiveInput { ego: &ego, plan: &plan, pose: &pose, leader: Some(&leader) };
        let bhat = provider.estimate(models, &input)?; // [B, N, K]
        let shift = t0.elapsed();
        let heading = Tensor::from_slice(x.heading).to_kind(Kind::Int64); // [B]
        let visible = Tensor::from_slice(&x.visible.iter().map(|&v| v as u8).collect::<Vec<u8>>()); // [B]
        let age = Tensor::from_slice(&x.age.iter().map(|&a| a as i32).collect::<Vec<i32>>()); // [B]
        Ok((belief_features(&b0, &bhat, &heading, &visible, &age, age_cap), shift))
    })
}

/// Object ids (channel 0) of `[B, vs, vs, 3]` images, appended to `out`.
pub fn object_ids(images: &[u8], out: &mut Vec<u8>) {
    out.extend(images.chunks_exact(3).map(|c| c[0]));
}
