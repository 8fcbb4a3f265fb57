//! Every parameter of the person-following task in one place, with its default and meaning.

/// Reward constants (SPEC §2, the predecessor's values).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Penalty for moving forward into the leader's cell.
    pub bump: f64,
    /// Penalty for sharing a cell with the leader after both acted.
    pub share: f64,
    /// Proximity bonus numerator: `near_bonus / (1 + d)` when `0 < d <= near`.
    pub near_bonus: f64,
    /// Bonus when the follower sees the leader (and `d <= near`).
    pub seen_bonus: f64,
    /// Bonus for escorting the leader to the goal (leader at the goal, seen, `d <= near`).
    pub escort_bonus: f64,
    /// Per-cell penalty `far_penalty · d` when `d > near`.
    pub far_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            bump: 0.01,
            share: 0.01,
            near_bonus: 1.5,
            seen_bonus: 0.5,
            escort_bonus: 100.0,
            far_penalty: 0.05,
        }
    }
}

/// How episodes are drawn (SPEC §2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Generator {
    /// The published task: a random SimpleCrossing map, the goal at (size − 2, size − 2), the
    /// follower at (1,1) facing right, the leader at (2,2) facing right (or the first free cell
    /// from there, breadth-first, from which the goal can be reached).
    V1,
    /// Task v2 (SPEC §2, amended 2026-12-19): the map as in v1, the follower's pose random, the
    /// leader in its view at plan distance ≤ `near` with a random heading, the goal drawn among
    /// cells at least `min_goal_distance` plan steps from the leader, and only episodes an
    /// omniscient follower can escort (the others are redrawn and counted).
    V2,
}

/// Who must see whom for the seen bonus, the escort and the unseen-on-goal ending, and what the
/// leader waits for (task v3, DECISIONS 119).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Witness {
    /// v1/v2: the follower must see the leader; the leader waits while the follower cannot see
    /// it or is farther than `near`.
    Follower,
    /// v3: the leader must see the follower (its cell in the leader's view, visible with the
    /// follower's perception model); the leader waits while it does not see the follower.
    Leader,
}

/// The named tasks (`--task NAME`): [`PersonFollowingConfig::preset`].
pub const PRESETS: [&str; 7] = ["pf9-v1", "pf9-v2", "pf11-v2", "pf13-v2", "pf9-v3", "pf11-v3", "pf13-v3"];

/// The person-following task's parameters. `Default` is PersonFollowing-9x9 (`pf9-v1`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PersonFollowingConfig {
    /// The episode generator (`v1`, the published task; `v2`, the unknown target).
    pub generator: Generator,
    /// Side of the square map, outer walls included (9; 11 and 15 are the larger variants).
    pub size: usize,
    /// Number of river wall lines (1), drawn from the lines x, y ∈ {2, 4, …, size − 3}.
    pub rivers: usize,
    /// Odd view size of both agents (5).
    pub view_size: usize,
    /// See through walls (true, the published setting); false is the occluded variant.
    pub see_through: bool,
    /// Episode length cap (200).
    pub max_steps: u32,
    /// Horizon H of the local planner's action sequence (8).
    pub horizon: usize,
    /// Plan distance up to which the follower counts as close (3).
    pub near: u16,
    /// Longest run of leader waits; it moves on the next step (2).
    pub max_waits: u32,
    /// Far steps in a row after which the episode is truncated as "lost" (3).
    pub lost_limit: u32,
    /// v2: the least plan distance (turns count) from the leader's start pose to the goal cell.
    pub min_goal_distance: u16,
    /// A leader standing on the goal unseen for `lost_limit` steps in a row ends the episode
    /// `unescorted` (v2 presets: true; closes the loophole of waiting unseen beside a leader on
    /// the goal, which otherwise out-earns escorting it).
    pub end_unseen_at_goal: bool,
    /// Task v3: the leader does not know where the goal is. It believes it is on the first cell
    /// of its search list (the corners, v1's goal cell first) that it has not found empty, walks
    /// its shortest plan there, and believes the goal is where it is once it sees it (DECISIONS
    /// 113). False: the leader knows the goal (v1/v2).
    pub leader_searches: bool,
    /// Who must see whom ([`Witness`]; v1/v2: the follower).
    pub witness: Witness,
    /// [`Witness::Leader`]: whether the leader sees a follower that shares its cell (its own
    /// cell is in its view, as the follower's is in the follower's). True in the v3 presets
    /// (DECISIONS 119, design A); false is design B.
    pub leader_sees_own_cell: bool,
    pub rewards: RewardConfig,
}

impl Default for PersonFollowingConfig {
    fn default() -> Self {
        PersonFollowingConfig {
            generator: Generator::V1,
            size: 9,
            rivers: 1,
            view_size: 5,
            see_through: true,
            max_steps: 200,
            horizon: 8,
            near: 3,
            max_waits: 2,
            lost_limit: 3,
            min_goal_distance: 6,
            end_unseen_at_goal: false,
            leader_searches: false,
            witness: Witness::Follower,
            leader_sees_own_cell: false,
            rewards: RewardConfig::default(),
        }
    }
}

/// A configuration that cannot make a task.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConfigError {
    #[error("map size must be odd and between 7 and 63, got {0}")]
    Size(usize),
    #[error("a {size}x{size} map has {max} river lines, {asked} asked for")]
    Rivers { size: usize, max: usize, asked: usize },
    #[error("view size must be odd and at least 3, got {0}")]
    ViewSize(usize),
    #[error("max_steps must be at least 1")]
    MaxSteps,
    #[error("horizon must be between 1 and 255, got {0}")]
    Horizon(usize),
    #[error("no task preset {0:?} (presets: pf9-v1, pf9-v2, pf11-v2, pf13-v2, pf9-v3, pf11-v3, pf13-v3)")]
    Preset(String),
    #[error("lost_limit must be at least 1")]
    LostLimit,
}

impl PersonFollowingConfig {
    /// A named task ([`PRESETS`]): `pf9-v1` is today's default task (kept for its numbers);
    /// `pf9-v2` (9×9, 1 river), `pf11-v2` (11×11, 2 rivers) and `pf13-v2` (13×13, 2 rivers) are
    /// task v2 with the goal at least `size − 3` plan steps from the leader's start; the v3 presets
    /// at the same sizes are task v3 (DECISIONS 119): v2's generator, occluding walls, a
    /// searching leader, and the leader as the witness.
    pub fn preset(name: &str) -> Result<PersonFollowingConfig, ConfigError> {
        let v2 = |size: usize, rivers: usize| PersonFollowingConfig {
            generator: Generator::V2,
            size,
            rivers,
            min_goal_distance: size as u16 - 3,
            end_unseen_at_goal: true,
            ..PersonFollowingConfig::default()
        };
        let v3 = |size: usize, rivers: usize| PersonFollowingConfig {
            see_through: false,
            leader_searches: true,
            witness: Witness::Leader,
            leader_sees_own_cell: true,
            ..v2(size, rivers)
        };
        match name {
            "pf9-v1" => Ok(PersonFollowingConfig::default()),
            "pf9-v2" => Ok(v2(9, 1)),
            "pf11-v2" => Ok(v2(11, 2)),
            "pf13-v2" => Ok(v2(13, 2)),
            "pf9-v3" => Ok(v3(9, 1)),
            "pf11-v3" => Ok(v3(11, 2)),
            "pf13-v3" => Ok(v3(13, 2)),
            other => Err(ConfigError::Preset(other.to_string())),
        }
    }

    /// Task specifications as the command lines take them: an optional preset name first, then
    /// `KEY=VALUE` overrides; returns the preset (pf9-v1 when none is named) and the overrides.
    pub fn from_specs(specs: &[String]) -> Result<(PersonFollowingConfig, &[String]), ConfigError> {
        match specs.first() {
            Some(name) if !name.contains('=') => Ok((PersonFollowingConfig::preset(name)?, &specs[1..])),
            _ => Ok((PersonFollowingConfig::default(), specs)),
        }
    }

    /// A preset ([`PersonFollowingConfig::preset`]) with `KEY=VALUE` overrides applied in order
    /// (keys as in this struct, `rewards.KEY` for the rewards; values read as JSON numbers or
    /// booleans, else as strings), validated.
    pub fn resolve(preset: &str, overrides: &[String]) -> Result<PersonFollowingConfig, String> {
        let base = PersonFollowingConfig::preset(preset).map_err(|e| e.to_string())?;
        let mut tree = serde_json::to_value(base).expect("the task config serialises");
        for o in overrides {
            let (key, raw) = o.split_once('=').ok_or_else(|| format!("override {o:?} is not KEY=VALUE"))?;
            let value =
                serde_json::from_str(raw.trim()).unwrap_or_else(|_| serde_json::Value::String(raw.into()));
            let mut node = &mut tree;
            for part in key.trim().split('.') {
                node = node
                    .get_mut(part)
                    .ok_or_else(|| format!("override {o:?}: the task has no setting {key:?}"))?;
            }
            *node = value;
        }
        let cfg: PersonFollowingConfig =
            serde_json::from_value(tree).map_err(|e| format!("task overrides: {e}"))?;
        cfg.validate().map_err(|e| e.to_string())?;
        Ok(cfg)
    }

    /// Number of candidate river lines for this size.
    pub fn river_lines(&self) -> usize {
        2 * (2..self.size.saturating_sub(2)).step_by(2).count()
    }

    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.size.is_multiple_of(2) || !(7..=63).contains(&self.size) {
            return Err(ConfigError::Size(self.size));
        }
        if self.rivers > self.river_lines() {
            return Err(ConfigError::Rivers { size: self.size, max: self.river_lines(), asked: self.rivers });
        }
        if self.view_size < 3 || self.view_size.is_multiple_of(2) {
            return Err(ConfigError::ViewSize(self.view_size));
        }
        if self.max_steps == 0 {
            return Err(ConfigError::MaxSteps);
        }
        if self.horizon == 0 || self.horizon > 255 {
            return Err(ConfigError::Horizon(self.horizon));
        }
        if self.lost_limit == 0 {
            return Err(ConfigError::LostLimit);
        }
        Ok(())
    }
}
