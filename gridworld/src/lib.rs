//! # gridworld
//!
//! A MiniGrid-compatible gridworld core and the person-following task of mindbridge (SPEC §1–§2).
//! Pure simulation: no libtorch, no network, no allocation per step.
//!
//! * [`object`], [`grid`], [`layout`]: MiniGrid's tables, the grid, text layouts.
//! * [`view`]: the egocentric view with MiniGrid's visibility flood fill.
//! * [`minigrid`]: `MiniGridEnv.step` rule for rule.
//! * [`task`]: the person-following task, its leader, its planners, and the batched environment.
//! * [`render`]: RGB frames in MiniGrid's palette, PNG and GIF.

pub mod grid;
pub mod layout;
pub mod minigrid;
pub mod object;
pub mod reference;
pub mod render;
pub mod replay;
pub mod task;
pub mod view;

pub use grid::{Action, Grid, Pose};
pub use layout::Layout;
pub use minigrid::{MiniGrid, MiniGridConfig, StepOutcome};
pub use object::{Color, Kind, Object};
