//! The run configuration: one TOML file whose every key has a documented default
//! (`RunConfig::default()`, printed by `learner --print-config`), overridable on the command line
//! with `--set section.key=value`, and written into the run directory (with the build's git
//! revision, `node::GIT_REVISION`).
//!
//! Overrides are applied to the TOML tree before it is deserialised, so a typo in a key or a value
//! of the wrong type is reported with its path instead of being ignored.

use std::path::Path;

use gridworld::task::PersonFollowingConfig;
use proto::Condition;
use serde::{Deserialize, Serialize};

use crate::models::{BridgeConfig, DqnConfig, PretrainSizes, WorldModelConfig};

/// Everything a run needs, shared by the learner and its actors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Run id: the key-space prefix `mindbridge/<run_id>/` and the run directory's name.
    pub run_id: String,
    /// Base seed: actor i seeds its environments with `seed + i`; the learner's torch and replay
    /// sampling derive theirs from it.
    pub seed: u64,
    /// Belief condition of SPEC §4: `sb`, `perfect`, `none` or `reference`.
    /// (Run configs written before the rename call it `belief`; they still load.)
    #[serde(alias = "belief")]
    pub condition: Condition,
    /// Training protocol (SPEC §7): `frozen` (the paper's: phase 1 pre-trains the world model and
    /// the bridge offline, they are frozen and broadcast once, phase 2 trains the DQN on the
    /// beliefs the actors ship) or `joint` (all three trained online together, an ablation).
    pub protocol: Protocol,
    /// Phase 1 of the `frozen` protocol, when `learner.pretrained` names no output to load:
    /// `models pretrain`'s pipeline (the scripted/random exploration mix, the world model then
    /// the bridge, the held-out quality report) with these sizes, `models pretrain`'s defaults.
    pub pretrain: PretrainSizes,
    /// The person-following task (PersonFollowing-9x9 by default).
    pub task: PersonFollowingConfig,
    pub actor: ActorConfig,
    pub learner: LearnerConfig,
    pub world_model: WorldModelConfig,
    pub bridge: BridgeConfig,
    pub dqn: DqnConfig,
    pub net: NetConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            run_id: "pf".into(),
            seed: 1,
            condition: Condition::Sb,
            protocol: Protocol::Frozen,
            pretrain: PretrainSizes::default(),
            task: PersonFollowingConfig::default(),
            actor: ActorConfig::default(),
            learner: LearnerConfig::default(),
            world_model: WorldModelConfig::default(),
            bridge: BridgeConfig::default(),
            dqn: DqnConfig::default(),
            net: NetConfig::default(),
        }
    }
}

/// The training protocol (SPEC §7).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// The paper's: pre-trained, frozen world model and bridge; the DQN learns from shipped beliefs.
    Frozen,
    /// World model, bridge and DQN trained online together (an ablation).
    Joint,
}

impl Protocol {
    /// `frozen` or `joint`.
    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Frozen => "frozen",
            Protocol::Joint => "joint",
        }
    }
}

/// What each actor does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// Environments B stepped in lockstep, one batched inference per step (16).
    pub num_envs: usize,
    /// Steps per experience batch k: a batch carries k + 1 observations per environment (16).
    pub send_every: usize,
    /// Batched steps per second an actor takes at most (0 = no cap: the learner's rate limiter
    /// paces the actors with ctl Hold/Release at `samples_per_insert`, so a fixed cap only
    /// matters where a user wants one, e.g. to leave CPU to other work).
    pub steps_per_second: f64,
    /// Perspective shifts kept per actor, keyed by their exact inputs (`models::cache`; 0 = off).
    /// About 0.4 KB each; the frozen `sb` and `reference` operators are pure functions, so a hit
    /// skips the operator and returns what it would.
    pub belief_cache: usize,
    /// Seconds between episode-summary reports on `stats/<actor>` (2).
    pub stats_every_s: f64,
    /// Seconds between latest-weights queries while some model has no weights yet (2).
    pub weights_query_every_s: f64,
    /// libtorch intra-op threads (1, SPEC §6).
    pub threads: usize,
    /// `cpu`, `cuda`, `cuda:N` or `auto`.
    pub device: String,
    /// Bound of the outbox, MiB (256): the encoded batches sent but not yet acknowledged by the
    /// learner, kept in memory and (with a sequence ledger) in the ledger's folder, and re-sent
    /// when a learner comes back. Full, it drops its oldest batch, counted by both sides (0: no
    /// outbox, fire and forget).
    pub outbox_mib: usize,
    /// Seconds after which an unacknowledged batch is sent again while a learner acknowledges
    /// others (5); a learner that (re)started gets the whole outbox at once.
    pub resend_after_s: f64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            num_envs: 16,
            send_every: 16,
            steps_per_second: 0.0,
            belief_cache: 100_000,
            stats_every_s: 2.0,
            weights_query_every_s: 2.0,
            threads: 1,
            device: "cpu".into(),
            outbox_mib: 256,
            resend_after_s: 5.0,
        }
    }
}

/// What the learner does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Replay capacity in experience tuples; the oldest are overwritten (200 000).
    pub replay_capacity: usize,
    /// A `models pretrain` output folder (`world_model.safetensors`, `bridge.safetensors`) that the
    /// frozen protocol loads instead of running phase 1 itself (empty: run phase 1 into
    /// `RUN/pretrained/`, or load that folder when it is already there).
    pub pretrained: String,
    /// Tuples in replay before the first update (2 000).
    pub min_replay: usize,
    /// Samples per update of each model (64).
    pub batch_size: usize,
    /// Reverb-style rate limit: DQN samples drawn per tuple inserted, at most (8). Updates wait
    /// while `drawn > samples_per_insert · inserted + spi_tolerance`.
    pub samples_per_insert: f64,
    /// Slack of the rate limiter, in samples (4 096).
    pub spi_tolerance: f64,
    /// World-model-only updates before the bridge and the DQN start (1 500): the policy is
    /// pointless over beliefs that do not yet encode the view.
    pub wm_warmup: u64,
    /// Update ratios: per learner iteration, a world-model update every `wm_every` iterations, a
    /// bridge update every `bridge_every`, a DQN update every `dqn_every` (1, 2, 1).
    pub wm_every: u64,
    pub bridge_every: u64,
    pub dqn_every: u64,
    /// Broadcast all weights every this many learner iterations (100).
    pub broadcast_every: u64,
    /// Seconds between checkpoints (60; one more is written at the end).
    pub checkpoint_every_s: f64,
    /// Checkpoints kept; older ones are deleted after each new one (3).
    pub checkpoints_kept: usize,
    /// Learner iterations between greedy evaluations on held-out episodes (1000; 0 = never); one more
    /// runs when the learner stops.
    pub eval_every: u64,
    /// Greedy evaluation episodes (200, SPEC §7: returns are bimodal): the first episode of each of
    /// the evaluation streams `(eval_seed, 0..eval_episodes)`, held out from training by
    /// `gridworld::task::split` and the same for every run and condition.
    pub eval_episodes: usize,
    /// Perspective shifts the greedy evaluation keeps (as `actor.belief_cache`; 0 = off).
    pub eval_cache: usize,
    /// Seed of the evaluation streams (1 000 000, `gridworld ceiling`'s default).
    pub eval_seed: u64,
    /// Budget: stop after this many environment steps received (80 000: the Fig. 2(b) budget,
    /// where every condition's greedy curve has flattened; 0 = no limit) ...
    pub max_env_steps: u64,
    /// ... or this many seconds of wall time (720; 0 = no limit), whichever comes first.
    pub max_seconds: f64,
    /// Seconds between progress lines and TensorBoard's training scalars in `RUN/tb/` (5), and
    /// between return-curve refreshes (15).
    pub progress_every_s: f64,
    pub plot_every_s: f64,
    /// Subscriber queue of experience batches; the callback blocks when it is full (256).
    pub queue: usize,
    /// Restarts in a row per local actor (of actors that died within a minute of starting) before
    /// the learner gives up on it (5).
    pub max_actor_restarts: u32,
    /// Highest actor id accepted (1 023): a batch from a larger id is rejected as `unknown_actor`.
    pub max_actor_id: u32,
    /// libtorch intra-op threads (1).
    pub threads: usize,
    /// `cpu`, `cuda`, `cuda:N` or `auto`.
    pub device: String,
    /// Keep the replay durable (true): every accepted batch is appended to `RUN/replay/` before
    /// it is acknowledged, and a resumed learner loads the replay it had (`learner::replay_log`).
    pub replay_log: bool,
    /// Size at which the replay log starts a new segment file, MiB (64); whole segments are
    /// deleted once the ring no longer holds any of their rows.
    pub replay_log_segment_mib: usize,
    /// Seconds between the acknowledgements sent to each actor (0.25).
    pub ack_every_s: f64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            replay_capacity: 200_000,
            pretrained: String::new(),
            min_replay: 2_000,
            batch_size: 64,
            samples_per_insert: 8.0,
            spi_tolerance: 4096.0,
            wm_warmup: 1_500,
            wm_every: 1,
            bridge_every: 2,
            dqn_every: 1,
            broadcast_every: 100,
            checkpoint_every_s: 60.0,
            checkpoints_kept: 3,
            eval_every: 1_000,
            eval_episodes: 200,
            eval_cache: 100_000,
            eval_seed: gridworld::task::split::EVAL_SEED,
            max_env_steps: 80_000,
            max_seconds: 720.0,
            progress_every_s: 5.0,
            plot_every_s: 15.0,
            queue: 256,
            max_actor_restarts: 5,
            max_actor_id: 1023,
            threads: 1,
            device: "cpu".into(),
            replay_log: true,
            replay_log_segment_mib: 64,
            ack_every_s: 0.25,
        }
    }
}

/// How a process joins Zenoh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Endpoint the embedded learner listens on (`tcp/127.0.0.1:7447`); local actors connect to it.
    pub listen: String,
    /// A Zenoh JSON5 config file (e.g. `broker-config/learner-client.json5`) used instead of the
    /// embedded set-up; empty = embedded.
    pub zenoh_config: String,
    /// Actor ids `0..max_actors` get a login in the run's credentials (SPEC §6): the embedded learner
    /// admits no other actor, and `learner --make-credentials` writes this many for a cluster.
    pub max_actors: u32,
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig { listen: "tcp/127.0.0.1:7447".into(), zenoh_config: String::new(), max_actors: 64 }
    }
}

/// Why a configuration could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading config file {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("config file {path} is not valid TOML: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error(transparent)]
    Override(#[from] crate::overrides::OverrideError),
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

impl RunConfig {
    /// The defaults, then `path` (if any), then each `key=value` override, validated.
    /// `dqn.input_dim` follows the world model's N, K and `dqn.pose_features`
    /// (`DqnConfig::input_dim_for`) unless the file or an override sets it, so that
    /// `--set dqn.pose_features=true` alone gives the ablation's wider input.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<RunConfig, ConfigError> {
        let mut tree = toml::Value::try_from(RunConfig::default()).expect("defaults serialise");
        let mut input_dim_set = false;
        if let Some(path) = path {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
            let file: toml::Value = toml::from_str(&text)
                .map_err(|source| ConfigError::Parse { path: path.display().to_string(), source })?;
            input_dim_set |= file.get("dqn").and_then(|d| d.get("input_dim")).is_some();
            merge(&mut tree, file);
        }
        for o in overrides {
            // `task=NAME` replaces the whole task section by a preset (SPEC §2: pf9-v1, pf9-v2,
            // pf11-v2, pf13-v2); later `task.KEY=VALUE` overrides apply to it.
            if let Some(("task", name)) =
                o.split_once('=').map(|(k, v)| (k.trim(), v.trim().trim_matches('"')))
            {
                let preset =
                    PersonFollowingConfig::preset(name).map_err(|e| ConfigError::Invalid(e.to_string()))?;
                tree["task"] = toml::Value::try_from(preset).expect("the task config serialises");
                continue;
            }
            crate::overrides::apply_override(&mut tree, o)?;
            input_dim_set |= o.split_once('=').is_some_and(|(key, _)| key.trim() == "dqn.input_dim");
        }
        let mut cfg: RunConfig =
            tree.try_into().map_err(|e: toml::de::Error| ConfigError::Invalid(e.message().to_string()))?;
        if !input_dim_set {
            cfg.dqn.input_dim = cfg.dqn.input_dim_for(cfg.world_model.n as usize, cfg.world_model.k as usize);
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }

    /// Checks what serde cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if proto::Keys::new(&self.run_id).is_err() {
            return bad(format!("run_id {:?} must be 1–64 characters of A–Z a–z 0–9 _ -", self.run_id));
        }
        if let Err(e) = self.task.validate() {
            return bad(format!("task: {e}"));
        }
        if self.net.max_actors == 0 || self.net.max_actors > 4096 {
            return bad(format!("net.max_actors = {} must be in 1..=4096", self.net.max_actors));
        }
        let a = &self.actor;
        if a.num_envs == 0 || a.num_envs > 1024 || a.send_every == 0 || a.send_every > 1024 {
            return bad("actor.num_envs and actor.send_every must be in 1..=1024".into());
        }
        if !(a.resend_after_s.is_finite() && a.resend_after_s > 0.0) || a.outbox_mib > 1 << 20 {
            return bad(format!(
                "actor.resend_after_s = {} must be > 0 and actor.outbox_mib = {} at most 1048576",
                a.resend_after_s, a.outbox_mib
            ));
        }
        let l = &self.learner;
        if l.batch_size == 0 || l.replay_capacity < l.batch_size || l.min_replay > l.replay_capacity {
            return bad(
                "learner: need 0 < batch_size <= replay_capacity and min_replay <= replay_capacity".into()
            );
        }
        if l.wm_every == 0
            || l.bridge_every == 0
            || l.dqn_every == 0
            || l.broadcast_every == 0
            || l.queue == 0
            || l.checkpoints_kept == 0
            || l.replay_log_segment_mib == 0
            || !(l.ack_every_s.is_finite() && l.ack_every_s > 0.0)
        {
            return bad("learner: the *_every ratios, broadcast_every, queue, checkpoints_kept and \
                 replay_log_segment_mib must be >= 1, ack_every_s > 0"
                .into());
        }
        if self.world_model.view_size as usize != self.task.view_size
            || self.bridge.horizon as usize != self.task.horizon
        {
            return bad(
                "world_model.view_size and bridge.horizon must match task.view_size and task.horizon".into(),
            );
        }
        let input_dim = self.dqn.input_dim_for(self.world_model.n as usize, self.world_model.k as usize);
        if self.dqn.input_dim != input_dim {
            return bad(format!(
                "dqn.input_dim = {} but the DQN's input is {input_dim} wide (SPEC §5: 2·N·K of the world model, \
                 + 8 with dqn.pose_features = true; it is {}): leave dqn.input_dim out to derive it (a \
                 config from before 2026-12-19 with 2·N·K + 8 needs dqn.pose_features = true)",
                self.dqn.input_dim, self.dqn.pose_features
            ));
        }
        let d = &self.dqn;
        let scale_ok = d.reward_scale.is_finite() && d.reward_scale > 0.0;
        if !scale_ok || !(0.0..=1.0).contains(&d.target_tau) {
            return bad(format!(
                "dqn: reward_scale must be finite and > 0 (got {}), target_tau in [0, 1] (got {})",
                d.reward_scale, d.target_tau
            ));
        }
        Ok(())
    }
}

impl RunConfig {
    /// Width of the beliefs each observation carries in this run: 2·N·K under the frozen protocol
    /// (the actors ship them), 0 under the joint one.
    pub fn belief_dim(&self) -> usize {
        match self.protocol {
            Protocol::Frozen => crate::belief_dim(self.world_model.n as usize, self.world_model.k as usize),
            Protocol::Joint => 0,
        }
    }
}

/// Merges `src` into `dst` table by table (values of `src` win).
fn merge(dst: &mut toml::Value, src: toml::Value) {
    match (dst, src) {
        (toml::Value::Table(d), toml::Value::Table(s)) => {
            for (k, v) in s {
                match d.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => merge(existing, v),
                    _ => {
                        d.insert(k, v);
                    }
                }
            }
        }
        (d, s) => *d = s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let cfg = RunConfig::default();
        let text = cfg.to_toml();
        let dir = std::env::temp_dir().join(format!("mb-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(&path, &text).unwrap();
        assert_eq!(RunConfig::load(Some(&path), &[]).unwrap(), cfg);
    }

    #[test]
    fn overrides_apply_and_typos_are_errors() {
        let cfg = RunConfig::load(None, &["learner.batch_size=32".into(), "condition=none".into()]).unwrap();
        assert_eq!(cfg.learner.batch_size, 32);
        assert_eq!(cfg.condition, Condition::NoBelief);
        let e = RunConfig::load(None, &["learner.batch_sise=32".into()]).unwrap_err().to_string();
        assert!(e.contains("no such key"), "{e}");
        let e = RunConfig::load(None, &["learner.batch_size=\"x\"".into()]).unwrap_err().to_string();
        assert!(e.contains("invalid"), "{e}");
        let e = RunConfig::load(None, &["condition=sbb".into()]).unwrap_err().to_string();
        assert!(e.contains("sbb") && e.contains("reference"), "{e}");
        assert!(matches!(RunConfig::load(None, &["nokey".into()]), Err(ConfigError::Override(_))));
    }

    #[test]
    fn a_task_preset_replaces_the_task_and_later_task_keys_apply_to_it() {
        let o = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let cfg =
            RunConfig::load(None, &o(&["task.lost_limit=5", "task=pf11-v2", "task.lost_limit=8"])).unwrap();
        let want =
            PersonFollowingConfig { lost_limit: 8, ..PersonFollowingConfig::preset("pf11-v2").unwrap() };
        assert_eq!(cfg.task, want);
        // What the learner writes into the run directory reads back as the same task.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, cfg.to_toml()).unwrap();
        assert_eq!(RunConfig::load(Some(&path), &[]).unwrap().task, want);
        let e = RunConfig::load(None, &o(&["task=pf10-v9"])).unwrap_err().to_string();
        assert!(e.contains("no task preset") && e.contains("pf9-v2"), "{e}");
    }

    #[test]
    fn an_unknown_key_in_any_section_of_a_file_is_an_error_naming_it() {
        let dir = std::env::temp_dir().join(format!("mb-config-typo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let sections = [
            "",
            "task",
            "task.rewards",
            "actor",
            "learner",
            "world_model",
            "world_model.tau",
            "bridge",
            "dqn",
            "net",
        ];
        for section in sections {
            let path = dir.join("typo.toml");
            let header = if section.is_empty() { String::new() } else { format!("[{section}]\n") };
            std::fs::write(&path, format!("{header}lr_typo = 0.5\n")).unwrap();
            let e = RunConfig::load(Some(&path), &[]).unwrap_err().to_string();
            assert!(e.contains("lr_typo"), "[{section}]: {e}");
        }
    }

    #[test]
    fn missing_file_is_a_clear_error() {
        let e = RunConfig::load(Some(Path::new("/nonexistent/run.toml")), &[]).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/run.toml"), "{e}");
    }

    #[test]
    fn the_dqn_input_width_follows_the_pose_ablation() {
        let paper = RunConfig::load(None, &[]).unwrap();
        assert!(!paper.dqn.pose_features);
        assert_eq!(paper.dqn.input_dim, 2 * 8 * 8, "the paper's [b_0 | b̂]");
        let ablation = RunConfig::load(None, &["dqn.pose_features=true".into()]).unwrap();
        assert_eq!(ablation.dqn.input_dim, 2 * 8 * 8 + 8, "one override is enough");
        // a run directory's config names input_dim and reloads as it was
        let dir = std::env::temp_dir().join(format!("mb-config-pose-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(&path, ablation.to_toml()).unwrap();
        assert_eq!(RunConfig::load(Some(&path), &[]).unwrap(), ablation);
        // a width that does not fit is an error that says what to set
        let e = RunConfig::load(None, &["dqn.pose_features=true".into(), "dqn.input_dim=128".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("input_dim = 128") && e.contains("136"), "{e}");
        std::fs::write(&path, "[dqn]\ninput_dim = 136\n").unwrap(); // a config from before 2026-12-19
        let e = RunConfig::load(Some(&path), &[]).unwrap_err().to_string();
        assert!(e.contains("dqn.pose_features = true"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
