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

/// The person-following task's parameters. `Default` is PersonFollowing-9x9.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PersonFollowingConfig {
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
    pub rewards: RewardConfig,
}

impl Default for PersonFollowingConfig {
    fn default() -> Self {
        PersonFollowingConfig {
            size: 9,
            rivers: 1,
            view_size: 5,
            see_through: true,
            max_steps: 200,
            horizon: 8,
            near: 3,
            max_waits: 2,
            lost_limit: 3,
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
}

impl PersonFollowingConfig {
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
        Ok(())
    }
}
