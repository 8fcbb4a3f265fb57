//! Fig. 2(a) (SPEC §7): one perspective shift as a picture (`mbexperiment shift`).
//!
//! The task is reset with a seed and stepped by the scripted follower (the expert of the
//! pre-training mix, `gridworld::task::scripted_follower`), so the scene is reproducible from two
//! numbers and the follower keeps the leader in sight. At that state the follower's observation
//! becomes a record row exactly as an actor writes it (`write_observation`), and the frozen
//! models run the shift the actor runs at decision time ([`models::bridge::perspective_shift_trace`],
//! the traced twin of what the `sb` provider calls), keeping every intermediate instead of only
//! b̂_n: b_0 = q(s | follower view), the plan a_0..a_{n−1}, the tilted marginals b̂_1..b̂_n and the
//! decoded b̂_n, which is drawn beside the true leader view. [`Scene`] holds those numbers,
//! [`draw`] lays them out with plotters over the MiniGrid-style frames of `gridworld::render`.

mod draw;

pub use draw::{HEIGHT, WIDTH, draw};

use std::path::Path;

use anyhow::{Context, bail};
use gridworld::grid::Pose;
use gridworld::task::plan::{FORWARD, LEFT, RIGHT, STAY};
use gridworld::task::{PersonFollowing, PersonFollowingConfig, scripted_follower, write_observation};
use models::belief::Models;
use models::bridge::{factor_kl, perspective_shift_trace, reference_rollout};
use models::tensors::ObsTensors;
use models::weights;
use obs::Observations;
use proto::Condition;
use proto::ModelId;
use serde::Serialize;
use tch::{Device, Kind as TensorKind, Tensor};

/// The world model and bridge of a `models pretrain` folder, loaded as the learner's phase 1 does
/// (`models::weights::PRETRAINED`), into an actor's inference copies built from `cfg` (the config that
/// made them). Nothing is written.
pub fn load_pretrained(
    cfg: &config::RunConfig,
    dir: &Path,
    device: Device,
) -> anyhow::Result<actor::ModelSet> {
    let mut set = actor::ModelSet::new(&cfg.world_model, &cfg.bridge, &cfg.dqn, device)
        .context("building the world model and the bridge")?;
    let [wm_file, bridge_file] = models::weights::PRETRAINED.map(models::weights::file_name);
    for (model, file, ours) in [
        (ModelId::WorldModel, wm_file, cfg.world_model.arch()),
        (ModelId::Bridge, bridge_file, cfg.bridge.arch()),
    ] {
        let path = dir.join(file);
        let arch = set.arch_hash(model).to_string();
        let vs = if model == ModelId::Bridge { &mut set.bridge_vs } else { &mut set.wm_vs };
        weights::load_file(vs, &path, &arch).with_context(|| {
            // the config a `models pretrain` file records, to say which --config/--set would fit it
            let made = std::fs::read(&path).ok().and_then(|b| weights::peek_meta(&b).ok()).and_then(|m| m.config);
            match made {
                Some(made) if made != ours => format!(
                    "loading {}: it was made with `{made}`, this command builds `{ours}`; pass the run config \
                     that made it (--config, --set)",
                    path.display()
                ),
                _ => format!("loading {} (make the folder with `models pretrain --out DIR`)", path.display()),
            }
        })?;
    }
    Ok(set)
}

/// The conditions whose shift is a path b̂_1..b̂_n to draw: `sb` and `reference` (`perfect` and
/// `none` are no rollout).
pub const DRAWABLE: [Condition; 2] = [Condition::Sb, Condition::Reference];

/// The perspective shift of `belief` after `steps` moves of the scripted follower from the reset of
/// seed `seed` ([`follow`], then [`shift`]).
pub fn scene(
    models: &Models,
    task: PersonFollowingConfig,
    seed: u64,
    steps: u32,
    condition: Condition,
    device: Device,
) -> anyhow::Result<Scene> {
    drawable(condition)?;
    shift(models, follow(task, seed, steps)?, seed, condition, device)
}

fn drawable(condition: Condition) -> anyhow::Result<()> {
    if !DRAWABLE.contains(&condition) {
        bail!("--condition {condition} is no path b̂_1..b̂_n to draw: use sb or reference");
    }
    Ok(())
}

/// The task after `steps` moves of the scripted follower from the reset of seed `seed` (stream 0).
/// An episode that ends first is an error: its last observation is no decision the actor takes.
pub fn follow(task: PersonFollowingConfig, seed: u64, steps: u32) -> anyhow::Result<PersonFollowing> {
    let mut env = PersonFollowing::new(task, seed, 0).context("resetting the person-following task")?;
    for t in 1..=steps {
        let action = scripted_follower(&mut env);
        let s = env.step(action).context("stepping the scripted follower")?;
        if s.terminated || s.truncated {
            bail!(
                "the episode of seed {seed} ended at step {t} ({}): pick --step below {t} or another --seed",
                s.end
            );
        }
    }
    Ok(env)
}

/// One perspective shift and what it was computed from: every number Fig. 2(a) shows.
pub struct Scene {
    pub seed: u64,
    /// Steps taken since the reset.
    pub step: u32,
    /// The belief condition whose b̂_t are drawn (`sb` or `reference`).
    pub condition: Condition,
    /// The task at the decision.
    pub env: PersonFollowing,
    /// State factors N and classes K.
    pub n: usize,
    pub k: usize,
    /// b_0 = q(s | follower view), [N·K] factor-major.
    pub b0: Vec<f32>,
    /// b̂_1..b̂_n, each [N·K] factor-major.
    pub path: Vec<Vec<f32>>,
    /// The counterfactual target b_n = q(s | leader view) (privileged), [N·K].
    pub target: Vec<f32>,
    /// Φ_SB's per-factor tilt gate [N] (`sb` only).
    pub gate: Option<Vec<f32>>,
    /// decode(b̂_n): per-cell object ids of the leader view it implies, [vs·vs] in `[vx][vy]` order.
    pub decoded: Vec<u8>,
}

/// Runs the perspective shift of `belief` (`sb` or `reference`, the two that are a path over t) on
/// the follower's observation in `env`, on `device`, with `models` frozen.
pub fn shift(
    models: &Models,
    env: PersonFollowing,
    seed: u64,
    condition: Condition,
    device: Device,
) -> anyhow::Result<Scene> {
    drawable(condition)?;
    let task = *env.config();
    let mut row = Observations::zeroed(1, task.view_size, task.horizon);
    write_observation(&mut row, 0, &env, 0, env.step_count() == 0);
    let x = ObsTensors::new(&row, device);
    let wm = models.world_model;
    let (marginals, gate) = match condition {
        Condition::Sb => {
            let bridge = models.bridge.context("the sb shift needs the bridge's weights")?;
            let trace = perspective_shift_trace(wm, bridge, &x.ego, &x.plan, &x.pose);
            (trace.marginals, Some(trace.potentials.gate.get(0)))
        }
        Condition::Reference => {
            (tch::no_grad(|| reference_rollout(wm, &wm.belief(&x.ego), &x.plan).beliefs), None)
        }
        _ => unreachable!("checked by drawable"),
    };
    let (target, decoded) = tch::no_grad(|| {
        (wm.belief(&x.leader).get(0), wm.decode_mode(marginals.last().expect("b̂_0 at least")).get(0))
    });
    let flat = |t: &Tensor| -> Vec<f32> {
        Vec::try_from(t.to_kind(TensorKind::Float).to_device(Device::Cpu).flatten(0, -1))
            .expect("a float tensor")
    };
    Ok(Scene {
        seed,
        step: env.step_count(),
        condition,
        n: wm.cfg.n as usize,
        k: wm.cfg.k as usize,
        b0: flat(&marginals[0].get(0)),
        path: marginals[1..].iter().map(|m| flat(&m.get(0))).collect(),
        target: flat(&target),
        gate: gate.as_ref().map(flat),
        decoded: flat(&decoded).into_iter().map(|id| id as u8).collect(),
        env,
    })
}

/// The numbers beside the picture (`PATH.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Numbers {
    pub seed: u64,
    pub step: u32,
    pub condition: Condition,
    /// Follower and leader poses (x, y, dir) and the goal cell.
    pub follower: [i32; 3],
    pub leader: [i32; 3],
    pub goal: [i32; 2],
    /// Whether the follower sees the leader now.
    pub leader_visible: bool,
    /// The planned actions a_0..a_{n−1}, by name.
    pub plan: Vec<&'static str>,
    /// Actions before the padding, and whether the plan reaches the leader's estimated pose.
    pub plan_len: usize,
    pub plan_reaches_leader: bool,
    /// Per factor: whether argmax b̂_n equals argmax b_n = q(s | leader view).
    pub factor_argmax_agrees: Vec<bool>,
    pub factors_agreeing: usize,
    /// Mean per-factor KL(b_n ‖ b̂_n).
    pub kl_target_estimate: f64,
    /// Share of the decoded view's cells equal to the true leader view's object ids.
    pub decoded_cell_accuracy: f64,
    pub gate: Option<Vec<f32>>,
}

impl Scene {
    /// The true leader view's object ids, [vs·vs] in `[vx][vy]` order.
    pub fn leader_ids(&self) -> Vec<u8> {
        Observations::object_ids(self.env.leader_image()).collect()
    }

    /// b̂_n, the estimate of the leader's belief.
    pub fn estimate(&self) -> &[f32] {
        self.path.last().unwrap_or(&self.b0)
    }

    /// The sidecar's numbers.
    pub fn numbers(&self) -> Numbers {
        let argmax = |b: &[f32]| -> Vec<usize> {
            b.chunks(self.k).map(|f| (0..self.k).max_by(|&i, &j| f[i].total_cmp(&f[j])).unwrap()).collect()
        };
        let agrees: Vec<bool> =
            argmax(self.estimate()).into_iter().zip(argmax(&self.target)).map(|(a, b)| a == b).collect();
        let truth = self.leader_ids();
        let same = self.decoded.iter().zip(&truth).filter(|(a, b)| a == b).count();
        let shape = [1, self.n as i64, self.k as i64];
        let kl = factor_kl(
            &Tensor::from_slice(&self.target).view(shape),
            &Tensor::from_slice(self.estimate()).view(shape),
        );
        let pose = |p: Pose| [p.x, p.y, i32::from(p.dir)];
        let (plan_len, plan_reaches_leader) = self.env.plan_info();
        let goal = self.env.goal();
        Numbers {
            seed: self.seed,
            step: self.step,
            condition: self.condition,
            follower: pose(self.env.follower()),
            leader: pose(self.env.leader()),
            goal: [goal.0, goal.1],
            leader_visible: self.env.leader_estimate().visible,
            plan: self.env.plan().iter().map(|&a| action_name(a).1).collect(),
            plan_len,
            plan_reaches_leader,
            factors_agreeing: agrees.iter().filter(|&&a| a).count(),
            factor_argmax_agrees: agrees,
            kl_target_estimate: kl.double_value(&[]),
            decoded_cell_accuracy: same as f64 / truth.len().max(1) as f64,
            gate: self.gate.clone(),
        }
    }
}

/// An arrow and a name for a follower action code.
fn action_name(a: u8) -> (&'static str, &'static str) {
    match a {
        LEFT => ("↺", "left"),
        RIGHT => ("↻", "right"),
        FORWARD => ("↑", "forward"),
        STAY => ("·", "stay"),
        _ => ("?", "unknown"),
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use models::belief::BeliefProvider;
    use models::bridge::BridgeConfig;
    use models::world_model::WorldModelConfig;

    /// A tiny, freshly initialised world model and bridge (no files needed).
    fn tiny() -> actor::ModelSet {
        let cfg = config::RunConfig {
            world_model: WorldModelConfig {
                hidden: 32,
                attn_dim: 16,
                trans_hidden: 16,
                ..Default::default()
            },
            bridge: BridgeConfig { hidden: 16, attn_dim: 8, ..Default::default() },
            ..Default::default()
        };
        actor::ModelSet::new(&cfg.world_model, &cfg.bridge, &cfg.dqn, Device::Cpu).unwrap()
    }

    #[test]
    fn the_scene_holds_every_intermediate_of_the_actors_shift() {
        let set = tiny();
        let models = set.models();
        let task = PersonFollowingConfig::default();
        let env = follow(task, 3, 2).unwrap();
        let s = shift(&models, env, 3, Condition::Sb, Device::Cpu).unwrap();
        let (n, k, h) = (8, 8, task.horizon);
        assert_eq!((s.n, s.k, s.step), (n, k, 2));
        assert_eq!(s.b0.len(), n * k);
        assert_eq!(s.path.len(), h);
        assert!(s.path.iter().all(|b| b.len() == n * k));
        assert_eq!(s.target.len(), n * k);
        assert_eq!(s.gate.as_ref().map(Vec::len), Some(n));
        assert_eq!(s.decoded.len(), task.view_size * task.view_size);
        for b in std::iter::once(&s.b0).chain(&s.path).chain([&s.target]) {
            for f in b.chunks(k) {
                assert!(
                    (f.iter().sum::<f32>() - 1.0).abs() < 1e-4,
                    "a factor sums to {}",
                    f.iter().sum::<f32>()
                );
            }
        }
        // b̂_n is what the actor's `sb` provider returns for the same record row
        let mut row = Observations::zeroed(1, task.view_size, task.horizon);
        write_observation(&mut row, 0, &s.env, 0, false);
        let want = models::belief::Sb.estimate(&models, &ObsTensors::new(&row, Device::Cpu)).unwrap();
        let want: Vec<f32> = Vec::try_from(want.flatten(0, -1)).unwrap();
        let err = want.iter().zip(s.estimate()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err < 1e-6, "b̂_n differs from the provider's by {err}");
        let numbers = s.numbers();
        assert_eq!(numbers.plan.len(), h);
        assert_eq!(numbers.factor_argmax_agrees.len(), n);
        assert!((0.0..=1.0).contains(&numbers.decoded_cell_accuracy));

        let reference =
            shift(&models, follow(task, 3, 2).unwrap(), 3, Condition::Reference, Device::Cpu).unwrap();
        assert_eq!((reference.path.len(), reference.gate), (h, None));
        assert_eq!(reference.b0, s.b0, "both shifts start at b_0");
        let perfect = shift(&models, follow(task, 3, 2).unwrap(), 3, Condition::Perfect, Device::Cpu);
        assert!(perfect.is_err());
    }

    #[test]
    fn the_figure_is_written_as_a_png_of_its_size() {
        let set = tiny();
        let s = shift(
            &set.models(),
            follow(PersonFollowingConfig::default(), 0, 1).unwrap(),
            0,
            Condition::Sb,
            Device::Cpu,
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fig2a.png");
        assert_eq!(draw(&s, &path).unwrap(), (WIDTH, HEIGHT));
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut rgb).unwrap();
        assert_eq!((info.width, info.height, info.color_type), (WIDTH, HEIGHT, png::ColorType::Rgb));
        // the map's agents and b_0's first cell are in it
        let has = |c: [u8; 3]| rgb.chunks(3).any(|p| p == c);
        assert!(has(gridworld::object::Color::Purple.rgb()) && has(gridworld::object::Color::Red.rgb()));
        let first = plotters::style::colors::colormaps::ViridisRGB::get_color(s.b0[0]);
        assert!(has([first.0, first.1, first.2]), "no heat-map cell coloured {first:?}");
    }

    #[test]
    fn an_episode_that_ends_first_is_an_error() {
        let err = follow(PersonFollowingConfig::default(), 0, 10_000).unwrap_err().to_string();
        assert!(err.contains("pick --step below"), "{err}");
    }
}
