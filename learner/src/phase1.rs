//! Phase 1 of the frozen protocol (SPEC §7, the paper's: "the potentials φ and ψ are trained
//! offline with epistemic counterfactuals"): the world model and then the bridge are trained from
//! exploration data, checked against the quality report's goals, frozen, and broadcast once;
//! phase 2 then trains only the DQN, on the beliefs the actors ship.
//!
//! The models come from a `models pretrain` output (`learner.pretrained`, `--pretrained DIR`), or
//! the learner runs the same pipeline itself into `RUN/pretrained/` with the sizes of the
//! `[pretrain]` config section: the scripted/random exploration mix of `models::rollouts`,
//! collected in the learner process (not yet by the actors), the held-out quality report written
//! beside the weights. A resumed run finds that folder and loads it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use config::RunConfig;
use models::pretrain::{PretrainConfig, run};
use models::weights::{PRETRAINED, file_name};
use tch::Device;

/// The folder of pre-trained models for this run: `learner.pretrained` if set (it must hold both
/// files), else `RUN/pretrained/`, where phase 1 runs first unless both files are already there.
pub fn prepare(cfg: &RunConfig, run_dir: &Path, device: Device) -> anyhow::Result<PathBuf> {
    let has_files = |dir: &Path| PRETRAINED.iter().all(|&m| dir.join(file_name(m)).is_file());
    if !cfg.learner.pretrained.is_empty() {
        let dir = PathBuf::from(&cfg.learner.pretrained);
        anyhow::ensure!(
            has_files(&dir),
            "--pretrained {}: want {} there (make them with `models pretrain --out {}`)",
            dir.display(),
            PRETRAINED.map(file_name).join(" and "),
            dir.display()
        );
        return Ok(dir);
    }
    let dir = run_dir.join("pretrained");
    if has_files(&dir) {
        return Ok(dir);
    }
    let p = &cfg.pretrain;
    // phase 1 runs before the local actors start: it may use every core (`pretrain.threads`),
    // and the learner's own intra-op count comes back after
    let learner_threads = tch::get_num_threads();
    let threads = p.resolved_threads();
    tracing::info!(
        tuples = p.tuples,
        wm_steps = p.wm_steps,
        bridge_steps = p.bridge_steps,
        batch = p.batch,
        threads,
        "phase 1: pre-training the world model and the bridge (frozen protocol)"
    );
    let pre = PretrainConfig {
        task: cfg.task,
        world_model: models::world_model::WorldModelConfig {
            lr_decay_steps: p.wm_steps as u64,
            ..cfg.world_model.clone()
        },
        bridge: cfg.bridge.clone(),
        sizes: p.clone(),
        seed: cfg.seed,
        device,
        progress_every_s: cfg.learner.progress_every_s,
        world_model_from: None,
    };
    tch::set_num_threads(threads as i32);
    let report = run(&pre);
    tch::set_num_threads(learner_threads);
    let report = report.context("phase 1 pre-training")?;
    report.save(&dir).with_context(|| format!("saving the pre-trained models into {}", dir.display()))?;
    tracing::info!(
        seconds = report.seconds_data + report.seconds_wm + report.seconds_bridge + report.seconds_report,
        reconstruction = report.world_model.recon_acc,
        next_step = report.world_model.next_acc,
        "phase 1 done; report in {}",
        dir.join(models::pretrain::REPORT_FILE).display()
    );
    for goal in report.unmet_goals() {
        tracing::warn!("phase 1 quality goal not met: {goal}");
    }
    Ok(dir)
}
