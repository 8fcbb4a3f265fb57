//! The `replay` record (SPEC §1): one JSON object per step, in the same shape the differential
//! test's Python side prints, so the two can be compared field by field.

use serde::{Deserialize, Serialize};

use crate::grid::Action;
use crate::layout::Layout;
use crate::minigrid::{EnvError, MiniGrid, MiniGridConfig};

/// One step of a replay (the reset observation has `action: None` and step 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayStep {
    pub step: u32,
    pub action: Option<u8>,
    /// `[x][y][c]` as MiniGrid's `obs["image"].tolist()`.
    pub image: Vec<Vec<[u8; 3]>>,
    pub direction: u8,
    pub agent_pos: [i32; 2],
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// Parses `a,b,c` action ids (0–6).
pub fn parse_actions(s: &str) -> Result<Vec<Action>, String> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<u8>().ok().and_then(Action::from_id).ok_or_else(|| {
                format!("bad action {t:?}: actions are ids 0-6 (left right forward pickup drop toggle done)")
            })
        })
        .collect()
}

fn record(
    env: &mut MiniGrid,
    buf: &mut [u8],
    step: u32,
    action: Option<u8>,
    reward: f64,
    terminated: bool,
    truncated: bool,
) -> ReplayStep {
    env.observe(buf);
    let vs = env.config.view_size;
    let image = (0..vs)
        .map(|x| {
            (0..vs)
                .map(|y| {
                    let i = (x * vs + y) * 3;
                    [buf[i], buf[i + 1], buf[i + 2]]
                })
                .collect()
        })
        .collect();
    ReplayStep {
        step,
        action,
        image,
        direction: env.agent.dir,
        agent_pos: [env.agent.x, env.agent.y],
        reward,
        terminated,
        truncated,
    }
}

/// Resets `layout` and applies `actions`, recording every observation. MiniGrid lets an agent
/// keep stepping after `terminated`/`truncated`, and so does this.
pub fn replay(
    layout: &Layout,
    config: MiniGridConfig,
    actions: &[Action],
) -> Result<Vec<ReplayStep>, EnvError> {
    let mut env = MiniGrid::from_layout(layout, config)?;
    let mut buf = vec![0u8; env.image_len()];
    let mut out = Vec::with_capacity(actions.len() + 1);
    out.push(record(&mut env, &mut buf, 0, None, 0.0, false, false));
    for (k, &a) in actions.iter().enumerate() {
        let o = env.step(a);
        out.push(record(
            &mut env,
            &mut buf,
            k as u32 + 1,
            Some(a as u8),
            o.reward,
            o.terminated,
            o.truncated,
        ));
    }
    Ok(out)
}
