//! Atomic checkpoints and resume.
//!
//! Layout: `RUN/checkpoints/v<version, 8 digits>-i<iteration, 10 digits>/` (`v00000042-i0000005000/`)
//! holding `{world_model,bridge,dqn}.safetensors` plus `state.json` (the counters, seed, config and
//! git revision), and `RUN/checkpoints/LATEST` naming the newest one.
//! A checkpoint is written into a temporary folder and renamed into place; LATEST is replaced
//! atomically after that, so a crash at any moment leaves the previous checkpoint intact. The replay
//! is not in the checkpoint: it lives in the replay log (`crate::replay_log`), whose position the
//! counters record; optimiser moments are not saved (documented in docs/DECISIONS.md), so Adam
//! restarts its averages after a resume.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use std::collections::BTreeMap;

use config::RunConfig;

use crate::delivery::Sequence;
use crate::trainer::Trainers;

/// Counters that survive a restart (the checkpoint sidecar).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Weights version last broadcast (all models share it).
    pub version: u64,
    /// Learner iterations done.
    pub iterations: u64,
    pub wm_updates: u64,
    pub bridge_updates: u64,
    pub dqn_updates: u64,
    /// Tuples accepted (one per environment step).
    pub env_steps: u64,
    pub batches: u64,
    pub batches_lost: u64,
    /// Episodes actors reported finished.
    pub episodes: u64,
    /// Rejected batches by reason label ([`proto::RejectReason::label`]).
    pub rejected: BTreeMap<String, u64>,
    /// Samples drawn by the DQN (the rate limiter's state).
    pub drawn: u64,
    /// Tuples inserted (the rate limiter's clock).
    pub inserted: u64,
    /// What the learner holds of each actor's batch sequence ([`crate::delivery`]), at the
    /// checkpoint; a resume continues it with the replay log's later records, so that every
    /// (actor, sequence) is taken once across crashes and sent = received + dropped + lost +
    /// missing holds exactly (actors keep their sequence in a ledger, `actor::ledger`).
    #[serde(default)]
    pub sequences: BTreeMap<u32, Sequence>,
    /// Checkpoints before acknowledged delivery: the last sequence number accepted per actor
    /// (read, never written: [`Counters::migrate`] turns it into `sequences`).
    #[serde(default, skip_serializing)]
    pub last_seq: BTreeMap<u32, u64>,
    /// Batches an actor dropped unacknowledged, its outbox full (`Stats::resend_from` passed them).
    #[serde(default)]
    pub batches_dropped: u64,
    /// Batches received again that the learner already held (re-sends), not inserted.
    #[serde(default)]
    pub duplicates: u64,
    /// Index of the replay log's next record when the checkpoint was written
    /// ([`crate::replay_log`]): the records from it on came after the checkpoint.
    #[serde(default)]
    pub replay_log_next: u64,
}

impl Counters {
    /// Reads a checkpoint written before acknowledged delivery: its last sequence numbers become
    /// sequences held up to them.
    pub fn migrate(&mut self) {
        for (actor, last) in std::mem::take(&mut self.last_seq) {
            self.sequences.entry(actor).or_insert(Sequence { next: last + 1, ..Sequence::default() });
        }
    }

    /// Batches missing from the actors' sequences now.
    pub fn missing(&self) -> u64 {
        self.sequences.values().map(Sequence::missing).sum()
    }
}

/// The sidecar.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct State {
    pub counters: Counters,
    pub seed: u64,
    pub run_id: String,
    pub git_revision: String,
    pub config_toml: String,
    pub wall_seconds: f64,
}

/// Writes a checkpoint of the models in `trainers` and `counters` under `run_dir`; keeps the newest
/// `keep`.
pub fn save(
    trainers: &Trainers,
    counters: &Counters,
    cfg: &RunConfig,
    run_dir: &Path,
    wall_seconds: f64,
    keep: usize,
) -> anyhow::Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("v{:08}-i{:010}", counters.version, counters.iterations);
    let dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    for model in proto::ModelId::ALL {
        let (bytes, _) = trainers.export(model, counters.version)?;
        fsio::write_atomic(&tmp.join(models::weights::file_name(model)), &bytes)?;
    }
    let state = State {
        counters: counters.clone(),
        seed: cfg.seed,
        run_id: cfg.run_id.clone(),
        git_revision: node::GIT_REVISION.to_string(),
        config_toml: cfg.to_toml(),
        wall_seconds,
    };
    fsio::write_atomic(&tmp.join("state.json"), serde_json::to_string_pretty(&state)?.as_bytes())?;
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&tmp, &dir).with_context(|| format!("publishing checkpoint {}", dir.display()))?;
    // The folder's rename is durable before LATEST can name it.
    fsio::sync_dir(&root).with_context(|| format!("syncing {}", root.display()))?;
    fsio::write_atomic(&root.join("LATEST"), name.as_bytes())?;
    // prune the oldest
    let mut all: Vec<String> = std::fs::read_dir(&root)?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('v'))
        .collect();
    all.sort();
    if all.len() > keep {
        for old in &all[..all.len() - keep] {
            let _ = std::fs::remove_dir_all(root.join(old));
        }
    }
    Ok(dir)
}

/// The newest checkpoint under `run_dir`, if any.
pub fn latest(run_dir: &Path) -> Option<PathBuf> {
    let root = run_dir.join("checkpoints");
    let name = std::fs::read_to_string(root.join("LATEST")).ok()?;
    let dir = root.join(name.trim());
    dir.join("state.json").exists().then_some(dir)
}

/// Loads the models of the checkpoint in `dir`, which must belong to run `run_id`, into
/// `trainers`; returns its sidecar (the counters and the wall seconds already spent).
pub fn restore(trainers: &mut Trainers, run_id: &str, dir: &Path) -> anyhow::Result<State> {
    let text = std::fs::read_to_string(dir.join("state.json"))
        .with_context(|| format!("reading {}", dir.join("state.json").display()))?;
    let mut state: State = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", dir.join("state.json").display()))?;
    state.counters.migrate();
    if state.run_id != run_id {
        anyhow::bail!("checkpoint {} belongs to run {:?}, not {:?}", dir.display(), state.run_id, run_id);
    }
    for model in proto::ModelId::ALL {
        let path = dir.join(models::weights::file_name(model));
        trainers.load(model, &path).with_context(|| format!("loading {}", path.display()))?;
    }
    Ok(state)
}

/// Loads every checkpoint under `run_dir` into one learner (as a resume would), printing version
/// and counters of each; an error names every one that did not load.
pub fn check_all(cfg: &config::RunConfig, run_dir: &Path) -> anyhow::Result<()> {
    let root = run_dir.join("checkpoints");
    let mut names: Vec<String> = std::fs::read_dir(&root)
        .with_context(|| format!("reading {}", root.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('v'))
        .collect();
    names.sort();
    if names.is_empty() {
        anyhow::bail!("no checkpoints in {}", root.display());
    }
    let mut trainers = Trainers::new(cfg, tch::Device::Cpu)?;
    let mut failed = Vec::new();
    for name in &names {
        match restore(&mut trainers, &cfg.run_id, &root.join(name)) {
            Ok(State { counters: c, wall_seconds: wall, .. }) => {
                println!(
                    "ok   {name}: version {} env steps {} batches {} lost {} dropped {} dqn updates {} replay log at {} wall {wall:.0} s",
                    c.version,
                    c.env_steps,
                    c.batches,
                    c.batches_lost,
                    c.batches_dropped,
                    c.dqn_updates,
                    c.replay_log_next
                );
            }
            Err(e) => {
                println!("FAIL {name}: {e:#}");
                failed.push(name.clone());
            }
        }
    }
    let latest = std::fs::read_to_string(root.join("LATEST")).unwrap_or_default();
    if !names.iter().any(|n| n == latest.trim()) {
        failed.push(format!("LATEST ({:?} names no checkpoint)", latest.trim()));
    }
    if !failed.is_empty() {
        anyhow::bail!("{} of {} checkpoints did not load: {}", failed.len(), names.len(), failed.join(", "));
    }
    println!("all {} checkpoints load; LATEST = {}", names.len(), latest.trim());
    Ok(())
}
