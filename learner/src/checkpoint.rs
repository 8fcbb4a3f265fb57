//! Atomic checkpoints and resume.
//!
//! Layout: `RUN/checkpoints/v00000042/{world_model,bridge,dqn}.safetensors` plus `state.json` (the
//! counters, seed, config and git revision), and `RUN/checkpoints/LATEST` naming the newest one.
//! A checkpoint is written into a temporary folder and renamed into place; LATEST is replaced
//! atomically after that, so a crash at any moment leaves the previous checkpoint intact. The replay
//! is not saved (it refills in seconds); optimiser moments are not saved either (documented in
//! docs/DECISIONS.md), so Adam restarts its averages after a resume.

use std::path::{Path, PathBuf};

use anyhow::Context;
use models::fsio;
use serde::{Deserialize, Serialize};

use crate::core::{Counters, Learner};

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

/// Writes a checkpoint of `learner` under `run_dir`; keeps the newest `keep`.
pub fn save(learner: &Learner, run_dir: &Path, wall_seconds: f64, keep: usize) -> anyhow::Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("v{:08}-i{:010}", learner.counters.version, learner.counters.iterations);
    let dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    for model in proto::ModelId::ALL {
        let (bytes, _) = learner.trainers.export(model, learner.counters.version)?;
        fsio::write_atomic(&tmp.join(format!("{model}.safetensors")), &bytes)?;
    }
    let state = State {
        counters: learner.counters.clone(),
        seed: learner.cfg.seed,
        run_id: learner.cfg.run_id.clone(),
        git_revision: node::config::git_revision(),
        config_toml: learner.cfg.to_toml(),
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

/// Loads the checkpoint in `dir` into `learner`; returns the wall seconds already spent.
pub fn restore(learner: &mut Learner, dir: &Path) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(dir.join("state.json"))
        .with_context(|| format!("reading {}", dir.join("state.json").display()))?;
    let state: State = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", dir.join("state.json").display()))?;
    if state.run_id != learner.cfg.run_id {
        anyhow::bail!(
            "checkpoint {} belongs to run {:?}, not {:?}",
            dir.display(),
            state.run_id,
            learner.cfg.run_id
        );
    }
    for model in proto::ModelId::ALL {
        let path = dir.join(format!("{model}.safetensors"));
        learner.trainers.load(model, &path).with_context(|| format!("loading {}", path.display()))?;
    }
    learner.restore(state.counters, state.wall_seconds);
    Ok(state.wall_seconds)
}

/// Loads every checkpoint under `run_dir` into one learner (as a resume would), printing version
/// and counters of each; an error names every one that did not load.
pub fn check_all(cfg: &node::RunConfig, run_dir: &Path) -> anyhow::Result<()> {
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
    let mut learner = Learner::new(cfg, tch::Device::Cpu)?;
    let mut failed = Vec::new();
    for name in &names {
        match restore(&mut learner, &root.join(name)) {
            Ok(wall) => {
                let c = &learner.counters;
                println!(
                    "ok   {name}: version {} env steps {} batches {} lost {} dqn updates {} wall {wall:.0} s",
                    c.version, c.env_steps, c.batches, c.batches_lost, c.dqn_updates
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

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> node::RunConfig {
        node::RunConfig::load(
            None,
            &["world_model.hidden=32".into(), "bridge.hidden=16".into(), "dqn.hidden=[16]".into()],
        )
        .unwrap()
    }

    #[test]
    fn save_then_restore_gives_the_same_weights_and_counters() {
        let cfg = small();
        let dir = std::env::temp_dir().join(format!("mb-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut a = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        a.counters.version = 7;
        a.counters.env_steps = 1234;
        a.counters.rejected.insert("malformed".into(), 2);
        for k in 0..5 {
            a.counters.iterations = k;
            save(&a, &dir, 1.5, 3).unwrap();
        }
        // only the newest 3 are kept, and LATEST names the newest
        let kept = std::fs::read_dir(dir.join("checkpoints"))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with('v'));
        assert_eq!(kept.count(), 3);
        let latest = latest(&dir).unwrap();
        assert!(latest.ends_with("v00000007-i0000000004"), "{}", latest.display());

        tch::manual_seed(99); // a different initialisation
        let mut b = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        assert_eq!(restore(&mut b, &latest).unwrap(), 1.5);
        assert_eq!(b.counters, a.counters);
        for model in proto::ModelId::ALL {
            let (x, _) = a.trainers.export(model, 7).unwrap();
            let (y, _) = b.trainers.export(model, 7).unwrap();
            let (px, py) = (
                safetensors::SafeTensors::deserialize(&x).unwrap(),
                safetensors::SafeTensors::deserialize(&y).unwrap(),
            );
            for (name, t) in px.tensors() {
                assert_eq!(
                    t.data(),
                    py.tensor(&name).unwrap().data(),
                    "{model}/{name} differs after restore"
                );
            }
        }
        // another run's checkpoint is refused
        let mut other = small();
        other.run_id = "other".into();
        let mut c = Learner::new(&other, tch::Device::Cpu).unwrap();
        assert!(restore(&mut c, &latest).unwrap_err().to_string().contains("belongs to run"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
