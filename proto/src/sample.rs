//! Valid example messages, deterministic in a seed, for tests and benchmarks (here and in the
//! crates that send and receive them). Every message built here passes [`crate::validate`] with
//! [`crate::Limits::default`].

use obs::flags;

use crate::SCHEMA_VERSION;
use crate::messages::{
    Ack, ActorReport, BatchShape, Control, ControlCommand, EpisodeSummary, ExperienceBatch, WeightVersions,
    WeightsMessage,
};
use crate::model::ModelId;

/// The run id of every sample message.
pub const RUN: &str = "sample-run";

/// The actor id of every sample message.
pub const ACTOR: u32 = 3;

/// SplitMix64: a tiny, good-enough generator so this module needs no dependency.
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n (n >= 1; the modulo bias is irrelevant here).
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    /// Uniform in [-1, 1).
    fn unit(&mut self) -> f32 {
        (self.below(1 << 24) as f32 / (1 << 23) as f32) - 1.0
    }
}

/// Versions derived from a seed (all >= 1).
fn versions(rng: &mut Mix) -> WeightVersions {
    crate::PerModel::from_fn(|_| 1 + rng.below(100))
}

/// A batch of `shape` with random but consistent contents: episodes that end (terminated or
/// truncated) and restart with `IS_FIRST` at the next observation, leader flags and ages that agree,
/// images inside MiniGrid's tables. `seq` is the seed.
pub fn experience(shape: BatchShape, seed: u64) -> ExperienceBatch {
    let mut rng = Mix(seed);
    let mut b = ExperienceBatch::zeroed(RUN, ACTOR, shape);
    b.seq = seed;
    b.behaviour = versions(&mut rng);
    let (t1, img, h) = (shape.steps as usize + 1, b.obs.image_len(), shape.horizon as usize);
    let o = &mut b.obs;
    for env in 0..shape.num_envs as usize {
        let mut episode = (env as u64) << 32 | rng.below(1000);
        let mut first = rng.below(2) == 0;
        for t in 0..t1 {
            let i = env * t1 + t;
            let mut f = 0;
            if first {
                episode += 1;
                f |= flags::IS_FIRST;
            } else {
                o.reward[i] = rng.unit();
                match rng.below(10) {
                    0 => {
                        f |= flags::TERMINATED;
                        o.end[i] = obs::End::Escorted.code();
                    }
                    1 => {
                        f |= flags::TRUNCATED;
                        o.end[i] = [obs::End::Lost, obs::End::MaxSteps][rng.below(2) as usize].code();
                    }
                    _ => {}
                }
            }
            first = f & (flags::TERMINATED | flags::TRUNCATED) != 0;
            o.episode[i] = episode;
            match rng.below(3) {
                0 => o.leader.age[i] = u16::MAX,
                1 => {
                    f |= flags::KNOWN | flags::VISIBLE;
                    o.leader.age[i] = 0;
                }
                _ => {
                    f |= flags::KNOWN;
                    o.leader.age[i] = 1 + rng.below(50) as u16;
                }
            }
            o.flags[i] = f;
            if o.belief_dim > 0 {
                o.flags[i] |= flags::BELIEFS;
                let d = o.belief_dim as usize;
                for p in &mut o.belief[i * d..(i + 1) * d] {
                    *p = rng.unit().abs().min(1.0);
                }
            }
            o.direction[i] = rng.below(4) as u8;
            o.leader.heading[i] = rng.below(4) as u8;
            o.leader.vx[i] = rng.below(17) as i16 - 8;
            o.leader.vy[i] = rng.below(17) as i16 - 8;
            o.leader_pose[3 * i..3 * i + 3].copy_from_slice(&[
                rng.below(17) as i32,
                rng.below(17) as i32,
                rng.below(4) as i32,
            ]);
            for p in &mut o.plan[i * h..(i + 1) * h] {
                *p = rng.below(4) as u8;
            }
            for image in [&mut o.ego_image, &mut o.leader_image] {
                for cell in image[i * img..(i + 1) * img].chunks_exact_mut(3) {
                    cell.copy_from_slice(&[rng.below(11) as u8, rng.below(6) as u8, rng.below(3) as u8]);
                }
            }
        }
    }
    for a in &mut b.action {
        *a = rng.below(4) as u8;
    }
    b
}

/// A real safetensors file holding one `U8` tensor `w` of `payload` bytes (values from the seed).
pub fn safetensors(payload: usize, seed: u64) -> Vec<u8> {
    let mut rng = Mix(seed);
    let mut header = format!(
        r#"{{"w":{{"dtype":"U8","shape":[{payload}],"data_offsets":[0,{payload}]}},"__metadata__":{{"format":"mindbridge-weights"}}}}"#
    );
    // safetensors pads the header with spaces so the data starts 8-byte aligned.
    while !header.len().is_multiple_of(8) {
        header.push(' ');
    }
    let mut bytes = Vec::with_capacity(8 + header.len() + payload);
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend((0..payload).map(|_| rng.next() as u8));
    bytes
}

/// Weights of `model` with a `payload`-byte tensor; version and step from the seed.
pub fn weights(model: ModelId, payload: usize, seed: u64) -> WeightsMessage {
    let mut rng = Mix(seed);
    WeightsMessage {
        schema: SCHEMA_VERSION,
        run_id: RUN.to_owned(),
        model,
        version: 1 + rng.below(1000),
        step: rng.below(1_000_000),
        arch_hash: format!("{:016x}{:016x}{:016x}{:016x}", rng.next(), rng.next(), rng.next(), rng.next()),
        safetensors: safetensors(payload, seed),
    }
}

/// A `Hello` report.
pub fn hello(seed: u64) -> ActorReport {
    let mut rng = Mix(seed);
    ActorReport::Hello {
        schema: SCHEMA_VERSION,
        run_id: RUN.to_owned(),
        actor_id: ACTOR,
        pid: 1000 + rng.below(60_000) as u32,
        num_envs: 16,
        condition: crate::Condition::Sb,
        seed: rng.next(),
        next_seq: rng.below(1 << 30),
    }
}

/// A `Stats` report with `finished` episode summaries.
pub fn stats(finished: usize, seed: u64) -> ActorReport {
    let mut rng = Mix(seed);
    let finished = (0..finished)
        .map(|_| EpisodeSummary {
            env: rng.below(16) as u16,
            episode: rng.next(),
            episode_return: 10.0 * rng.unit(),
            length: 1 + rng.below(500) as u32,
            end: obs::End::ENDINGS[rng.below(obs::End::ENDINGS.len() as u64) as usize].code(),
            behaviour: versions(&mut rng),
        })
        .collect();
    ActorReport::Stats {
        schema: SCHEMA_VERSION,
        run_id: RUN.to_owned(),
        actor_id: ACTOR,
        seq: seed,
        env_steps: rng.below(1 << 40),
        episodes: rng.below(1 << 20),
        weights: versions(&mut rng),
        steps_per_second: 1000.0 * (1.0 + rng.unit()),
        finished,
        resend_from: rng.below(1 << 30),
    }
}

/// An acknowledgement.
pub fn ack(seed: u64) -> Ack {
    let mut rng = Mix(seed);
    Ack::new(RUN, ACTOR, rng.next(), rng.below(1 << 30))
}

/// A control message.
pub fn control(command: ControlCommand) -> Control {
    Control::new(RUN, command)
}

/// The shape the tests call realistic: 16 streams, 16 steps, 5×5 views, 8-step plans.
pub const REALISTIC: BatchShape =
    BatchShape { num_envs: 16, steps: 16, view_size: 5, horizon: 8, belief_dim: 0 };

/// The smallest legal shape: 1 stream, 1 step, 3×3 views, 1-step plans.
pub const TINY: BatchShape = BatchShape { num_envs: 1, steps: 1, view_size: 3, horizon: 1, belief_dim: 0 };
