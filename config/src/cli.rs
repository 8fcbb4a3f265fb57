//! The command-line flags every binary that loads a run config takes: `--config`, `--set`,
//! `--condition`, `--pretrained` and `--joint`, in one `clap` group so the learner, the actor and
//! `mbserial` read them alike.

use std::path::PathBuf;

use proto::Condition;

use crate::run::{ConfigError, RunConfig};

/// `--config FILE --set KEY=VALUE… --condition CONDITION`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ConfigArgs {
    /// Run config (TOML); every key not in it keeps its default (`learner --print-config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override a config key, e.g. --set learner.max_seconds=60 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Belief condition (same as --set condition=...; `--belief` is its older name).
    #[arg(long, visible_alias = "belief")]
    pub condition: Option<Condition>,
    /// Frozen protocol: load the world model and bridge from this `models pretrain` output instead
    /// of running phase 1 (same as --set learner.pretrained=DIR).
    #[arg(long, value_name = "DIR")]
    pub pretrained: Option<PathBuf>,
    /// Train world model, bridge and DQN online together, the ablation of SPEC §7 (same as
    /// --set protocol=joint).
    #[arg(long)]
    pub joint: bool,
}

impl ConfigArgs {
    /// The config these flags name, with `extra` overrides applied after `--set`'s.
    pub fn load(&self, extra: &[String]) -> Result<RunConfig, ConfigError> {
        let mut set = self.set.clone();
        if let Some(c) = self.condition {
            set.push(format!("condition={c}"));
        }
        if let Some(dir) = &self.pretrained {
            // a TOML string; absolute, so that the actors and a resumed run find it too
            let dir = std::path::absolute(dir).unwrap_or_else(|_| dir.clone());
            set.push(format!("learner.pretrained={}", toml::Value::String(dir.display().to_string())));
        }
        if self.joint {
            set.push("protocol=\"joint\"".into());
        }
        set.extend_from_slice(extra);
        RunConfig::load(self.config.as_deref(), &set)
    }
}
