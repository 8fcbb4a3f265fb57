//! The observation record as model input: [`ObsTensors`] is what the bridge trains on and what
//! every belief provider reads, built from an [`obs::Observations`] in one place.

use obs::{Observations, Tuples, flags};
use tch::{Device, Kind, Tensor};

use crate::world_model::WorldModelBatch;

pub use config::POSE_DIM;

/// A batch of observations as tensors on one device.
pub struct ObsTensors {
    /// [B, vs, vs] i64 object ids of the follower's view.
    pub ego: Tensor,
    /// [B, vs, vs] i64 object ids of the leader's view (privileged: only `perfect` and training
    /// read it).
    pub leader: Tensor,
    /// [B, H] i64 the local planner's actions.
    pub plan: Tensor,
    /// [B, POSE_DIM] f32 the leader's relative pose.
    pub pose: Tensor,
}

impl ObsTensors {
    /// Every row of `obs`.
    pub fn new(obs: &Observations, device: Device) -> ObsTensors {
        let (b, h) = (obs.len() as i64, obs.horizon as i64);
        ObsTensors {
            ego: object_ids(&obs.ego_image, obs, device),
            leader: object_ids(&obs.leader_image, obs, device),
            plan: Tensor::from_slice(&obs.plan).view([b, h]).to_kind(Kind::Int64).to_device(device),
            pose: pose_features(obs).to_device(device),
        }
    }

    /// The same tensors, shared (no copy).
    pub fn shallow_clone(&self) -> ObsTensors {
        ObsTensors {
            ego: self.ego.shallow_clone(),
            leader: self.leader.shallow_clone(),
            plan: self.plan.shallow_clone(),
            pose: self.pose.shallow_clone(),
        }
    }

    /// The rows `index` ([M] i64 on the same device), in that order.
    pub fn rows(&self, index: &Tensor) -> ObsTensors {
        ObsTensors {
            ego: self.ego.index_select(0, index),
            leader: self.leader.index_select(0, index),
            plan: self.plan.index_select(0, index),
            pose: self.pose.index_select(0, index),
        }
    }
}

/// The world model's batch of `tuples`: (o_t, a_t, o_{t+1}) as follower-view ids and actions.
pub fn world_model_batch(tuples: &Tuples, device: Device) -> WorldModelBatch {
    WorldModelBatch {
        obs: object_ids(&tuples.s.ego_image, &tuples.s, device),
        action: Tensor::from_slice(&tuples.action).to_kind(Kind::Int64).to_device(device),
        next_obs: object_ids(&tuples.next.ego_image, &tuples.next, device),
    }
}

/// Object ids (channel 0) of an image column of `obs`: [B, vs, vs] i64 on `device`.
pub fn object_ids(image: &[u8], obs: &Observations, device: Device) -> Tensor {
    let (b, vs) = (obs.len() as i64, obs.view_size as i64);
    Tensor::from_slice(image).view([b, vs, vs, 3]).select(-1, 0).to_kind(Kind::Int64).to_device(device)
}

/// The leader's relative pose as features [B, 8] f32 (SPEC §4), one [`pose_row`] per row: the
/// bridge's input, and the DQN's only under the `dqn.pose_features` ablation (SPEC §5, amended
/// 2026-12-19; see [`crate::policy::dqn_input`]).
pub fn pose_features(obs: &Observations) -> Tensor {
    let out: Vec<f32> = (0..obs.len()).flat_map(|i| pose_row(obs, i)).collect();
    Tensor::from_slice(&out).view([obs.len() as i64, POSE_DIM])
}

/// The pose features of row `i` of `obs`: view column and row scaled by the view size, heading
/// one-hot (4), visible flag, age scaled to [0, 1] (capped at 16 steps; never seen = 1).
pub fn pose_row(obs: &Observations, i: usize) -> [f32; POSE_DIM as usize] {
    let (vs, p) = (obs.view_size as f32, &obs.leader);
    let heading = |h: u8| (p.heading[i] == h) as u8 as f32;
    [
        p.vx[i] as f32 / vs,
        p.vy[i] as f32 / vs,
        heading(0),
        heading(1),
        heading(2),
        heading(3),
        obs.flag(i, flags::VISIBLE) as u8 as f32,
        (p.age[i].min(16) as f32) / 16.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_become_tensors() {
        let mut o = Observations::zeroed(2, 3, 2);
        o.ego_image[..3].copy_from_slice(&[5, 1, 0]); // row 0, cell 0: object 5
        o.leader_image[27 + 3 * 8] = 8; // row 1, cell 8: object 8
        o.plan.copy_from_slice(&[0, 1, 2, 3]);
        o.leader.vx.copy_from_slice(&[3, -6]);
        o.leader.vy.copy_from_slice(&[0, 1]);
        o.leader.heading.copy_from_slice(&[2, 0]);
        o.leader.age.copy_from_slice(&[0, u16::MAX]);
        o.flags.copy_from_slice(&[flags::VISIBLE | flags::KNOWN, 0]);
        let t = ObsTensors::new(&o, Device::Cpu);
        assert_eq!(t.ego.size(), vec![2, 3, 3]);
        assert_eq!(t.ego.int64_value(&[0, 0, 0]), 5);
        assert_eq!(t.leader.int64_value(&[1, 2, 2]), 8);
        assert_eq!(Vec::<i64>::try_from(t.plan.flatten(0, -1)).unwrap(), vec![0, 1, 2, 3]);
        let rows: Vec<Vec<f32>> = (0..2).map(|i| Vec::<f32>::try_from(t.pose.get(i)).unwrap()).collect();
        assert_eq!(rows[0], vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
        assert_eq!(rows[1], vec![-2.0, 1.0 / 3.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn pose_features_layout() {
        let mut o = Observations::zeroed(5, 5, 1);
        o.leader.vx.copy_from_slice(&[-2, 1, 0, 2, 0]);
        o.leader.vy.copy_from_slice(&[3, 0, -1, 2, 0]);
        o.leader.heading.copy_from_slice(&[0, 3, 1, 2, 1]);
        o.flags.copy_from_slice(&[
            flags::VISIBLE | flags::KNOWN,
            flags::KNOWN,
            0,
            flags::VISIBLE | flags::KNOWN,
            flags::KNOWN,
        ]);
        o.leader.age.copy_from_slice(&[0, 20, u16::MAX, 4, 16]);
        let f = pose_features(&o);
        assert_eq!(f.size(), vec![5, POSE_DIM]);
        assert_eq!(f.kind(), Kind::Float);
        let got: Vec<f32> = Vec::try_from(f.view([-1])).unwrap();
        #[rustfmt::skip]
        let want: [f32; 40] = [
            -0.4, 0.6,  1., 0., 0., 0.,  1.,  0.0,
             0.2, 0.0,  0., 0., 0., 1.,  0.,  1.0, // age 20 is capped at 16
             0.0, -0.2, 0., 1., 0., 0.,  0.,  1.0, // never seen
             0.4, 0.4,  0., 0., 1., 0.,  1.,  0.25,
             0.0, 0.0,  0., 1., 0., 0.,  0.,  1.0,
        ];
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((g - w).abs() < 1e-7, "feature {} of row {}: {g}, want {w}", i % 8, i / 8);
        }
    }
}
