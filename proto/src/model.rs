//! The identities of the system: which model a weights message carries, and which belief
//! condition a run acts under. Types, not strings, so that a per-model table is indexed by one, a
//! new case is a compile error everywhere it matters, and a config, a flag, a message and a folder
//! name all spell a condition the same way.

use wincode::{SchemaRead, SchemaWrite};

/// One of the three models whose weights travel, in the order the learner trains them.
/// On the wire: its `u32` variant index (bincode enum layout).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    SchemaWrite,
    SchemaRead,
    strum::VariantArray,
    strum::IntoStaticStr,
    strum::EnumString,
)]
#[strum(serialize_all = "snake_case")]
pub enum ModelId {
    /// The world model (encoder, decoder, transition Ṫ).
    WorldModel,
    /// The amortized bridge Φ_SB.
    Bridge,
    /// The Q-network.
    Dqn,
}

impl ModelId {
    /// Every model, in training order; `ALL[m.index()] == m`.
    pub const ALL: [ModelId; 3] = [ModelId::WorldModel, ModelId::Bridge, ModelId::Dqn];

    /// The name used in keys (`weights/<name>`), metric labels and file names: the variant's
    /// in snake case (`world_model`, `bridge`, `dqn`).
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// Position in [`ModelId::ALL`], for per-model tables.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The model called `name` ([`ModelId::as_str`]).
    pub fn parse(name: &str) -> Option<ModelId> {
        name.parse().ok()
    }
}

impl std::fmt::Display for ModelId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The belief condition of a run (SPEC §4): which estimate b̂ of the leader's belief the policy
/// gets. One name everywhere: `sb`, `perfect`, `none`, `reference` in configs (serde), on the
/// command line (clap), in folder names and logs (Display/FromStr); on the wire its `u32` variant
/// index (bincode enum layout), so an actor's hello carries it typed.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    SchemaWrite,
    SchemaRead,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
    strum::IntoStaticStr,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum Condition {
    /// The amortized Schrödinger bridge Φ_SB (ours).
    Sb,
    /// q(s | leader view): privileged, the upper baseline.
    Perfect,
    /// Uniform: no perspective-taking.
    #[serde(rename = "none")]
    #[value(name = "none")]
    #[strum(serialize = "none")]
    NoBelief,
    /// The reference rollout b_n: the local model without the bridge.
    Reference,
}

impl Condition {
    /// Every condition, in the paper's order (the figures' order too).
    pub const ALL: [Condition; 4] =
        [Condition::Sb, Condition::Perfect, Condition::NoBelief, Condition::Reference];

    /// The condition's name (`sb`, `perfect`, `none`, `reference`).
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// Whether acting under this condition needs `model`'s weights: the world model (b_0 is in
    /// every policy input) and the DQN always, the bridge only for `sb`.
    pub fn needs(self, model: ModelId) -> bool {
        match model {
            ModelId::WorldModel | ModelId::Dqn => true,
            ModelId::Bridge => self == Condition::Sb,
        }
    }
}

impl std::fmt::Display for Condition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A condition name that is none of the four.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("unknown belief condition {0:?}: use sb, perfect, none or reference")]
pub struct UnknownCondition(pub String);

impl std::str::FromStr for Condition {
    type Err = UnknownCondition;
    fn from_str(s: &str) -> Result<Condition, UnknownCondition> {
        Condition::ALL.into_iter().find(|c| c.as_str() == s).ok_or_else(|| UnknownCondition(s.to_string()))
    }
}

/// A table with one `T` per model, indexed by [`ModelId`]. On the wire: the three values in
/// [`ModelId::ALL`] order (a fixed-size array: no length).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, SchemaWrite, SchemaRead)]
pub struct PerModel<T>(pub [T; 3]);

impl<T> PerModel<T> {
    /// The table `f(m)` for every model.
    pub fn from_fn(mut f: impl FnMut(ModelId) -> T) -> PerModel<T> {
        PerModel(ModelId::ALL.map(&mut f))
    }

    /// (model, value) pairs in training order.
    pub fn iter(&self) -> impl Iterator<Item = (ModelId, &T)> {
        ModelId::ALL.into_iter().zip(self.0.iter())
    }
}

impl<T> std::ops::Index<ModelId> for PerModel<T> {
    type Output = T;
    fn index(&self, m: ModelId) -> &T {
        &self.0[m.index()]
    }
}

impl<T> std::ops::IndexMut<ModelId> for PerModel<T> {
    fn index_mut(&mut self, m: ModelId) -> &mut T {
        &mut self.0[m.index()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_index_the_table() {
        for (i, m) in ModelId::ALL.into_iter().enumerate() {
            assert_eq!(m.index(), i);
            assert_eq!(ModelId::parse(m.as_str()), Some(m));
        }
        assert_eq!(ModelId::parse("dqn2"), None);
        assert_eq!(
            ModelId::ALL.as_slice(),
            <ModelId as strum::VariantArray>::VARIANTS,
            "ALL in declaration order"
        );
        let mut t = PerModel::from_fn(|m| m.index() * 10);
        t[ModelId::Dqn] += 1;
        assert_eq!(t.0, [0, 10, 21]);
    }

    #[test]
    fn a_condition_has_one_name_in_every_table() {
        use clap::ValueEnum;
        for c in Condition::ALL {
            let name = c.as_str();
            assert_eq!(name.parse::<Condition>(), Ok(c));
            assert_eq!(c.to_possible_value().unwrap().get_name(), name, "clap");
            let toml = serde_json::to_string(&c).unwrap();
            assert_eq!(toml, format!("\"{name}\""), "serde");
        }
        assert_eq!(Condition::NoBelief.as_str(), "none");
        assert_eq!(Condition::value_variants(), Condition::ALL, "ALL in declaration order");
    }
}
