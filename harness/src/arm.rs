//! The arms of an experiment (SPEC §7, amended 2026-12-22): a belief condition and the context it
//! is given. The paper's four conditions differ in b̂ and in what b̂ was computed from: the bridge
//! reads the leader's observed relative pose x̂, `reference` and `perfect` do not. The controls give
//! every condition the same context, so that arms differ in b̂ alone:
//!
//! | arm             | belief provider | DQN input                  | bridge                       |
//! |-----------------|-----------------|----------------------------|------------------------------|
//! | `sb`            | Φ_SB            | [b_0 \| b̂]                 | tokens: b_0, plan, pose x̂    |
//! | `sb-plan`       | Φ_SB            | [b_0 \| b̂]                 | tokens: b_0, plan (no pose)  |
//! | `perfect`, …    | as named        | [b_0 \| b̂]                 | –                            |
//! | `none-ctx`, …   | as named        | [b_0 \| b̂ \| ctx]          | (`sb-ctx`: with pose tokens) |
//!
//! ctx is what the bridge is given about the leader: the 8 pose features (last-seen relative
//! position and heading carried by odometry, visibility, age; `dqn.pose_features`). An arm is a
//! [`Condition`] plus two learner settings, so the wire, the actors and the learner know only the
//! condition; the arm's name is what `summary.csv`, the run directories and `--conditions` say.

use std::fmt;
use std::str::FromStr;

use proto::Condition;

/// One arm: a condition, whether the DQN is given the context block, and whether the bridge is
/// the one trained without pose tokens (`sb` only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Arm {
    pub condition: Condition,
    /// The context block ([b_0 | b̂ | ctx]; `--set dqn.pose_features=true`): name suffix `-ctx`.
    pub ctx: bool,
    /// The bridge without pose tokens (`--set bridge.pose_tokens=false`, the experiment's
    /// `pretrained-plan` models): name suffix `-plan`, `sb` only.
    pub plan_bridge: bool,
}

/// Why a name is no arm.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "{0:?} is no condition: name one of sb, perfect, none, reference, optionally with -ctx (the same \
     context block for every condition: none-ctx, reference-ctx, perfect-ctx, sb-ctx), or sb-plan (the \
     bridge without pose tokens)"
)]
pub struct UnknownArm(pub String);

impl Arm {
    /// The paper's condition, with the paper's input.
    pub const fn paper(condition: Condition) -> Arm {
        Arm { condition, ctx: false, plan_bridge: false }
    }

    /// The learner flags that make a run of `condition` this arm (besides `--condition` and
    /// `--pretrained`).
    pub fn learner_flags(self) -> Vec<String> {
        let mut v = Vec::new();
        if self.ctx {
            v.extend(["--set".into(), "dqn.pose_features=true".into()]);
        }
        if self.plan_bridge {
            v.extend(["--set".into(), "bridge.pose_tokens=false".into()]);
        }
        v
    }

    /// A number of its own per arm (the condition's index in [`Condition::ALL`], + 4 with the
    /// plan bridge, + 8 with the context block): the paper's four keep the bootstrap streams they
    /// had when the summary knew only conditions.
    pub fn code(self) -> u64 {
        self.condition_index() as u64 + 4 * u64::from(self.plan_bridge) + 8 * u64::from(self.ctx)
    }

    /// The condition's place in [`Condition::ALL`].
    fn condition_index(self) -> usize {
        Condition::ALL.iter().position(|&c| c == self.condition).expect("ALL lists every condition")
    }

    /// Where the arm sorts in tables and figures: the paper's four in [`Condition::ALL`] order,
    /// then `sb-plan`, then the arms with the context block.
    pub fn order(self) -> (bool, bool, usize) {
        (self.ctx, self.plan_bridge, self.condition_index())
    }
}

impl fmt::Display for Arm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.condition)?;
        if self.plan_bridge {
            f.write_str("-plan")?;
        }
        if self.ctx {
            f.write_str("-ctx")?;
        }
        Ok(())
    }
}

impl FromStr for Arm {
    type Err = UnknownArm;
    fn from_str(s: &str) -> Result<Arm, UnknownArm> {
        let unknown = || UnknownArm(s.to_string());
        let (rest, ctx) = match s.strip_suffix("-ctx") {
            Some(rest) => (rest, true),
            None => (s, false),
        };
        let (rest, plan_bridge) = match rest.strip_suffix("-plan") {
            Some(rest) => (rest, true),
            None => (rest, false),
        };
        let condition: Condition = rest.parse().map_err(|_| unknown())?;
        if plan_bridge && condition != Condition::Sb {
            return Err(unknown());
        }
        Ok(Arm { condition, ctx, plan_bridge })
    }
}

impl serde::Serialize for Arm {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_say_what_the_arm_is() {
        let cases = [
            ("sb", Arm::paper(Condition::Sb), vec![]),
            ("none", Arm::paper(Condition::NoBelief), vec![]),
            (
                "none-ctx",
                Arm { condition: Condition::NoBelief, ctx: true, plan_bridge: false },
                vec!["--set", "dqn.pose_features=true"],
            ),
            (
                "perfect-ctx",
                Arm { condition: Condition::Perfect, ctx: true, plan_bridge: false },
                vec!["--set", "dqn.pose_features=true"],
            ),
            (
                "reference-ctx",
                Arm { condition: Condition::Reference, ctx: true, plan_bridge: false },
                vec!["--set", "dqn.pose_features=true"],
            ),
            (
                "sb-plan",
                Arm { condition: Condition::Sb, ctx: false, plan_bridge: true },
                vec!["--set", "bridge.pose_tokens=false"],
            ),
            (
                "sb-plan-ctx",
                Arm { condition: Condition::Sb, ctx: true, plan_bridge: true },
                vec!["--set", "dqn.pose_features=true", "--set", "bridge.pose_tokens=false"],
            ),
        ];
        for (name, arm, flags) in cases {
            assert_eq!(name.parse::<Arm>(), Ok(arm), "{name}");
            assert_eq!(arm.to_string(), name);
            assert_eq!(arm.learner_flags(), flags, "{name}");
        }
        for bad in ["", "ctx", "none-plan", "sb-ctx-plan", "SB", "perfect-ctx-ctx", "sb-"] {
            let err = bad.parse::<Arm>().unwrap_err().to_string();
            assert!(err.contains(&format!("{bad:?}")) && err.contains("none-ctx"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_paper_arms_come_first_then_the_controls() {
        let mut arms: Vec<Arm> = ["perfect-ctx", "sb-plan", "none-ctx", "reference", "sb", "none"]
            .map(|n| n.parse().unwrap())
            .into();
        arms.sort_by_key(|a| a.order());
        let names: Vec<String> = arms.iter().map(Arm::to_string).collect();
        assert_eq!(names, ["sb", "none", "reference", "sb-plan", "perfect-ctx", "none-ctx"]);
    }
}
