//! The MiniGrid-compatible single-agent environment: `MiniGridEnv.step` and `gen_obs`, rule for
//! rule (SPEC §1). Observations are byte-identical to the Python package's for the same layout,
//! pose and actions; `tests/minigrid_diff.rs` checks that against the real package.

use crate::grid::{Action, Grid, Pose};
use crate::layout::Layout;
use crate::object::{DOOR_LOCKED, DOOR_OPEN, Kind, Object};
use crate::view::{ViewScratch, gen_view};

/// Parameters MiniGrid takes in its constructor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MiniGridConfig {
    /// Odd view size, at least 3 (MiniGrid's `agent_view_size`, default 7).
    pub view_size: usize,
    /// Skip the visibility flood fill (`see_through_walls`, MiniGrid's default false).
    pub see_through: bool,
    /// Truncate once `step_count >= max_steps`.
    pub max_steps: u32,
}

impl Default for MiniGridConfig {
    fn default() -> Self {
        MiniGridConfig { view_size: 7, see_through: false, max_steps: 100 }
    }
}

/// What one step returns besides the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// One MiniGrid agent in a grid. The grid holds no agent; `carrying` holds what the agent holds.
#[derive(Clone, Debug)]
pub struct MiniGrid {
    pub grid: Grid,
    pub agent: Pose,
    pub carrying: Option<Object>,
    pub step_count: u32,
    pub config: MiniGridConfig,
    scratch: ViewScratch,
}

/// Why an environment could not be built.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum EnvError {
    #[error("the layout has no agent: draw one of > v < ^ on an empty cell")]
    NoAgent,
    #[error("the agent at ({0}, {1}) stands on a cell it cannot enter")]
    BadStart(i32, i32),
    #[error("the view size must be odd and at least 3, got {0}")]
    BadViewSize(usize),
    #[error("max_steps must be at least 1")]
    BadMaxSteps,
}

impl MiniGrid {
    /// An environment over `grid` with the agent at `agent`, after MiniGrid's `reset`.
    pub fn new(grid: Grid, agent: Pose, config: MiniGridConfig) -> Result<MiniGrid, EnvError> {
        if config.view_size < 3 || config.view_size.is_multiple_of(2) {
            return Err(EnvError::BadViewSize(config.view_size));
        }
        if config.max_steps == 0 {
            return Err(EnvError::BadMaxSteps);
        }
        if !grid.contains(agent.x, agent.y) || !crate::object::enterable(grid.get(agent.x, agent.y)) {
            return Err(EnvError::BadStart(agent.x, agent.y));
        }
        Ok(MiniGrid {
            grid,
            agent,
            carrying: None,
            step_count: 0,
            config,
            scratch: ViewScratch::new(config.view_size),
        })
    }

    /// An environment from a parsed text layout.
    pub fn from_layout(layout: &Layout, config: MiniGridConfig) -> Result<MiniGrid, EnvError> {
        let agent = layout.agent.ok_or(EnvError::NoAgent)?;
        MiniGrid::new(layout.grid.clone(), agent, config)
    }

    /// Bytes in one observation image.
    pub fn image_len(&self) -> usize {
        self.config.view_size * self.config.view_size * 3
    }

    /// Writes the current observation image (`[vx][vy][c]`) into `image`.
    pub fn observe(&mut self, image: &mut [u8]) {
        gen_view(&self.grid, self.agent, self.config.see_through, self.carrying, &mut self.scratch, image);
    }

    /// The visibility mask of the last observation.
    pub fn scratch(&self) -> &ViewScratch {
        &self.scratch
    }

    /// MiniGrid's `_reward`: `1 − 0.9 · step_count / max_steps`.
    pub fn goal_reward(&self) -> f64 {
        1.0 - 0.9 * (self.step_count as f64 / self.config.max_steps as f64)
    }

    /// One `MiniGridEnv.step` without the observation (call [`MiniGrid::observe`] for it).
    pub fn step(&mut self, action: Action) -> StepOutcome {
        self.step_count += 1;
        let mut reward = 0.0;
        let mut terminated = false;
        let (fx, fy) = self.agent.front();
        let fwd = self.grid.get(fx, fy);
        match action {
            Action::Left => self.agent = self.agent.left(),
            Action::Right => self.agent = self.agent.right(),
            Action::Forward => {
                if crate::object::enterable(fwd) {
                    self.agent.x = fx;
                    self.agent.y = fy;
                }
                match fwd.map(|o| o.kind) {
                    Some(Kind::Goal) => {
                        terminated = true;
                        reward = self.goal_reward();
                    }
                    Some(Kind::Lava) => terminated = true,
                    _ => {}
                }
            }
            Action::Pickup => {
                if let Some(o) = fwd
                    && o.can_pickup()
                    && self.carrying.is_none()
                {
                    self.carrying = Some(o);
                    self.grid.set(fx, fy, None);
                }
            }
            Action::Drop => {
                if fwd.is_none() && self.carrying.is_some() {
                    self.grid.set(fx, fy, self.carrying.take());
                }
            }
            Action::Toggle => {
                if let Some(o) = fwd {
                    self.toggle(o, fx, fy);
                }
            }
            Action::Done => {}
        }
        let truncated = self.step_count >= self.config.max_steps;
        StepOutcome { reward, terminated, truncated }
    }

    /// `WorldObj.toggle` for doors and boxes; other objects ignore it.
    fn toggle(&mut self, mut o: Object, x: i32, y: i32) {
        match o.kind {
            Kind::Door if o.state == DOOR_LOCKED => {
                if let Some(k) = self.carrying
                    && k.kind == Kind::Key
                    && k.color == o.color
                {
                    o.state = DOOR_OPEN;
                    self.grid.set(x, y, Some(o));
                }
            }
            Kind::Door => {
                o.state = if o.state == DOOR_OPEN { crate::object::DOOR_CLOSED } else { DOOR_OPEN };
                self.grid.set(x, y, Some(o));
            }
            Kind::Box => {
                let inner = o.contains.map(|(kind, color)| Object::new(kind, color));
                self.grid.set(x, y, inner);
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(text: &str, max_steps: u32) -> MiniGrid {
        let cfg = MiniGridConfig { view_size: 5, see_through: false, max_steps };
        MiniGrid::from_layout(&Layout::parse(text).unwrap(), cfg).unwrap()
    }

    #[test]
    fn goal_reward_and_truncation() {
        let mut e = env("####\n#>G#\n####\n", 10);
        let o = e.step(Action::Forward);
        assert!(o.terminated && !o.truncated);
        assert_eq!(o.reward, 1.0 - 0.9 * (1.0 / 10.0));
        let mut e = env("####\n#>.#\n####\n", 2);
        assert!(!e.step(Action::Done).truncated);
        assert!(e.step(Action::Done).truncated);
    }

    #[test]
    fn keys_doors_and_boxes() {
        let mut e = env("######\n#>KZ.#\n######\n\n2,1 yellow\n3,1 yellow\n", 50);
        e.step(Action::Pickup);
        assert_eq!(e.carrying.map(|o| o.kind), Some(Kind::Key));
        e.step(Action::Forward);
        assert_eq!(e.agent.x, 2);
        e.step(Action::Toggle);
        assert_eq!(e.grid.get(3, 1).unwrap().state, DOOR_OPEN);
        e.step(Action::Forward);
        assert_eq!(e.agent.x, 3);
        let mut e = env("#####\n#>X.#\n#####\n\n2,1 red contains ball green\n", 50);
        e.step(Action::Toggle);
        assert_eq!(
            e.grid.get(2, 1).map(|o| (o.kind, o.color)),
            Some((Kind::Ball, crate::object::Color::Green))
        );
        // a locked door without the matching key stays locked
        let mut e = env("####\n#>Z#\n####\n", 50);
        e.step(Action::Toggle);
        assert_eq!(e.grid.get(2, 1).unwrap().state, DOOR_LOCKED);
    }
}
