//! Every Zenoh key expression of SPEC §6, in one place. All live under `mindbridge/<run>/`:
//!
//! | key | direction | what |
//! |---|---|---|
//! | `experience/<actor>` | actor → learner | [`crate::ExperienceBatch`], congestion control Block |
//! | `weights/<model>` | learner → actors | [`crate::WeightsMessage`] broadcasts (actors keep the latest) |
//! | `weights/<model>/latest` | queryable on the learner | the current weights, for a new or restarted actor |
//! | `actors/<actor>` | liveliness token | membership |
//! | `stats/<actor>` | actor → learner | [`crate::ActorReport`] |
//! | `ctl/<target>` | learner / operator → actors | [`crate::Control`]; target `all` or an actor id |
//!
//! The run id is validated once, in [`Keys::new`], so every key built from it is a valid key
//! expression (no `*`, `$`, `#`, `?` or `/` can sneak in).

use crate::model::ModelId;
use crate::reject::Reject;

/// The first chunk of every key.
pub const KEY_ROOT: &str = "mindbridge";

/// The `ctl/<target>` target that addresses every actor.
pub const CTL_ALL: &str = "all";

/// Longest run id, in characters.
pub const MAX_RUN_ID_LEN: usize = 64;

/// Checks a run id: 1..=64 characters of `[A-Za-z0-9_-]` (safe inside a Zenoh key expression and a
/// file name).
pub fn run_id(id: &str) -> Result<(), Reject> {
    if id.is_empty() || id.len() > MAX_RUN_ID_LEN {
        return Err(Reject::invalid("run_id", format!("{} bytes, want 1..={MAX_RUN_ID_LEN}", id.len())));
    }
    if let Some(c) = id.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-')) {
        return Err(Reject::invalid("run_id", format!("{c:?} is not one of [A-Za-z0-9_-]")));
    }
    Ok(())
}

/// Whom a control message addresses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CtlTarget {
    /// Every actor ([`CTL_ALL`]).
    All,
    /// One actor.
    Actor(u32),
}

impl CtlTarget {
    /// `all` or a canonical decimal actor id.
    pub fn parse(s: &str) -> Option<CtlTarget> {
        if s == CTL_ALL { Some(CtlTarget::All) } else { canonical_id(s).map(CtlTarget::Actor) }
    }

    /// Whether actor `id` is addressed.
    pub fn includes(self, id: u32) -> bool {
        match self {
            CtlTarget::All => true,
            CtlTarget::Actor(a) => a == id,
        }
    }
}

impl std::fmt::Display for CtlTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CtlTarget::All => f.write_str(CTL_ALL),
            CtlTarget::Actor(a) => write!(f, "{a}"),
        }
    }
}

/// Key expressions of one run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Keys {
    run: String,
}

impl Keys {
    /// Keys of run `run`, which must be a valid run id (1..=64 chars of `[A-Za-z0-9_-]`).
    pub fn new(run: &str) -> Result<Keys, Reject> {
        run_id(run)?;
        Ok(Keys { run: run.to_owned() })
    }

    /// The run id.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// `mindbridge/<run>/<rest>`.
    fn key(&self, rest: std::fmt::Arguments<'_>) -> String {
        format!("{KEY_ROOT}/{}/{rest}", self.run)
    }

    /// `…/experience/<actor>`: where actor `actor` puts its experience batches.
    pub fn experience(&self, actor: u32) -> String {
        self.key(format_args!("experience/{actor}"))
    }

    /// `…/experience/*`: the learner's subscription to every actor's batches.
    pub fn experience_all(&self) -> String {
        self.key(format_args!("experience/*"))
    }

    /// `…/weights/<model>`: where the learner broadcasts `model`'s weights.
    pub fn weights(&self, model: ModelId) -> String {
        self.key(format_args!("weights/{model}"))
    }

    /// `…/weights/*`: an actor's subscription to every model's broadcasts.
    pub fn weights_all(&self) -> String {
        self.key(format_args!("weights/*"))
    }

    /// `…/weights/<model>/latest`: the learner's queryable for `model`'s current weights.
    pub fn weights_latest(&self, model: ModelId) -> String {
        self.key(format_args!("weights/{model}/latest"))
    }

    /// `…/weights/*/latest`: a query for every model's current weights.
    pub fn weights_latest_all(&self) -> String {
        self.key(format_args!("weights/*/latest"))
    }

    /// `…/actors/<actor>`: actor `actor`'s liveliness token.
    pub fn actor_token(&self, actor: u32) -> String {
        self.key(format_args!("actors/{actor}"))
    }

    /// `…/actors/*`: every actor's liveliness token (membership).
    pub fn actors_all(&self) -> String {
        self.key(format_args!("actors/*"))
    }

    /// `…/stats/<actor>`: where actor `actor` puts its reports.
    pub fn stats(&self, actor: u32) -> String {
        self.key(format_args!("stats/{actor}"))
    }

    /// `…/stats/*`: the learner's subscription to every actor's reports.
    pub fn stats_all(&self) -> String {
        self.key(format_args!("stats/*"))
    }

    /// `…/ack/<actor>`: where the learner acknowledges actor `actor`'s batches ([`crate::Ack`]).
    pub fn ack(&self, actor: u32) -> String {
        self.key(format_args!("ack/{actor}"))
    }

    /// `…/ack/*`: every actor's acknowledgements (for tools; an actor subscribes to its own).
    pub fn ack_all(&self) -> String {
        self.key(format_args!("ack/*"))
    }

    /// `…/ctl/<target>`: control for `target` (`all` or an actor id in decimal).
    pub fn ctl(&self, target: CtlTarget) -> String {
        self.key(format_args!("ctl/{target}"))
    }

    /// `…/ctl/**`: an actor's subscription to all control (it then keeps `all` and its own id).
    pub fn ctl_all(&self) -> String {
        self.key(format_args!("ctl/**"))
    }
}

/// A canonical decimal `u32`: no sign, no leading zeros.
fn canonical_id(s: &str) -> Option<u32> {
    let canonical =
        !s.is_empty() && s.bytes().all(|c| c.is_ascii_digit()) && (s == "0" || !s.starts_with('0'));
    if canonical { s.parse().ok() } else { None }
}

/// The chunks of `mindbridge/<run>/<kind>/<rest…>`: (kind, rest).
fn kind_and_rest(key: &str) -> Option<(&str, &str)> {
    let mut chunks = key.splitn(4, '/');
    let (root, _run, kind, rest) = (chunks.next()?, chunks.next()?, chunks.next()?, chunks.next()?);
    (root == KEY_ROOT).then_some((kind, rest))
}

/// The actor id of a `…/experience/<actor>`, `…/stats/<actor>`, `…/actors/<actor>` or
/// `…/ack/<actor>` key.
pub fn actor_from_key(key: &str) -> Option<u32> {
    let (kind, rest) = kind_and_rest(key)?;
    if matches!(kind, "experience" | "stats" | "actors" | "ack") { canonical_id(rest) } else { None }
}

/// The model of a `mindbridge/<run>/weights/<model>[/latest]` key (None for a model this build
/// does not know).
pub fn model_from_key(key: &str) -> Option<ModelId> {
    let (kind, rest) = kind_and_rest(key)?;
    let model = rest.strip_suffix("/latest").unwrap_or(rest);
    if kind == "weights" { ModelId::parse(model) } else { None }
}

/// The target of a `mindbridge/<run>/ctl/<target>` key.
pub fn ctl_target_from_key(key: &str) -> Option<CtlTarget> {
    let (kind, rest) = kind_and_rest(key)?;
    if kind == "ctl" { CtlTarget::parse(rest) } else { None }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_of_spec_6() {
        let k = Keys::new("run-1").unwrap();
        assert_eq!(k.run(), "run-1");
        assert_eq!(k.experience(7), "mindbridge/run-1/experience/7");
        assert_eq!(k.experience_all(), "mindbridge/run-1/experience/*");
        assert_eq!(k.weights(ModelId::Dqn), "mindbridge/run-1/weights/dqn");
        assert_eq!(k.weights_all(), "mindbridge/run-1/weights/*");
        assert_eq!(k.weights_latest(ModelId::Bridge), "mindbridge/run-1/weights/bridge/latest");
        assert_eq!(k.weights_latest_all(), "mindbridge/run-1/weights/*/latest");
        assert_eq!(k.actor_token(3), "mindbridge/run-1/actors/3");
        assert_eq!(k.actors_all(), "mindbridge/run-1/actors/*");
        assert_eq!(k.stats(0), "mindbridge/run-1/stats/0");
        assert_eq!(k.stats_all(), "mindbridge/run-1/stats/*");
        assert_eq!(k.ack(3), "mindbridge/run-1/ack/3");
        assert_eq!(k.ack_all(), "mindbridge/run-1/ack/*");
        assert_eq!(actor_from_key(&k.ack(3)), Some(3));
        assert_eq!(k.ctl(CtlTarget::All), "mindbridge/run-1/ctl/all");
        assert_eq!(k.ctl(CtlTarget::Actor(12)), "mindbridge/run-1/ctl/12");
        assert_eq!(k.ctl_all(), "mindbridge/run-1/ctl/**");
    }

    #[test]
    fn bad_run_ids_are_refused() {
        for bad in ["", "a/b", "a*", "$x", "a b", "é", &"x".repeat(65)] {
            let err = Keys::new(bad).unwrap_err();
            assert!(matches!(err, Reject::Invalid { field: "run_id", .. }), "{bad:?}: {err}");
        }
        assert!(Keys::new(&"x".repeat(64)).is_ok());
        assert!(Keys::new("A_z-09").is_ok());
    }

    #[test]
    fn actors_come_back_from_their_keys() {
        let k = Keys::new("r").unwrap();
        for a in [0, 1, 42, u32::MAX] {
            assert_eq!(actor_from_key(&k.experience(a)), Some(a));
            assert_eq!(actor_from_key(&k.stats(a)), Some(a));
            assert_eq!(actor_from_key(&k.actor_token(a)), Some(a));
        }
        for bad in ["", "x/", "x/+3", "x/03", "x/-1", "x/4294967296", "x/all", "x/1a"] {
            assert_eq!(actor_from_key(&format!("mindbridge/r/stats/{bad}")), None, "{bad:?}");
        }
        assert_eq!(actor_from_key("mindbridge/r/weights/3"), None);
        assert_eq!(actor_from_key("other/r/stats/3"), None);
    }

    #[test]
    fn models_come_back_from_their_keys() {
        // A run may be called "weights": the chunk position, not the word, decides.
        let k = Keys::new("weights").unwrap();
        for m in ModelId::ALL {
            assert_eq!(model_from_key(&k.weights(m)), Some(m));
            assert_eq!(model_from_key(&k.weights_latest(m)), Some(m));
        }
        assert_eq!(model_from_key("mindbridge/r/weights/dqn2"), None);
        assert_eq!(model_from_key("mindbridge/r/weights/dqn/latest/x"), None);
        assert_eq!(model_from_key("mindbridge/weights/stats/3"), None);
        assert_eq!(model_from_key("mindbridge/r/weights/"), None);
        assert_eq!(model_from_key("other/r/weights/dqn"), None);
        for t in [CtlTarget::All, CtlTarget::Actor(5)] {
            assert_eq!(ctl_target_from_key(&k.ctl(t)), Some(t));
            assert_eq!(CtlTarget::parse(&t.to_string()), Some(t));
        }
        assert_eq!(ctl_target_from_key(&k.stats(5)), None);
        assert_eq!(ctl_target_from_key("mindbridge/r/ctl/05"), None);
        assert_eq!(ctl_target_from_key("mindbridge/r/ctl/5/x"), None);
        assert!(
            CtlTarget::All.includes(9) && CtlTarget::Actor(9).includes(9) && !CtlTarget::Actor(8).includes(9)
        );
    }
}
