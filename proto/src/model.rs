//! The identities of the system: which model a weights message carries. A type, not a string, so
//! that a per-model table is indexed by it and a new model is a compile error everywhere it matters.

use wincode::{SchemaRead, SchemaWrite};

/// One of the three models whose weights travel, in the order the learner trains them.
/// On the wire: its `u32` variant index (bincode enum layout).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, SchemaWrite, SchemaRead)]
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

    /// The name used in keys (`weights/<name>`), metric labels and file names.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelId::WorldModel => "world_model",
            ModelId::Bridge => "bridge",
            ModelId::Dqn => "dqn",
        }
    }

    /// Position in [`ModelId::ALL`], for per-model tables.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The model called `name` ([`ModelId::as_str`]).
    pub fn parse(name: &str) -> Option<ModelId> {
        ModelId::ALL.into_iter().find(|m| m.as_str() == name)
    }
}

impl std::fmt::Display for ModelId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A table with one `T` per model, indexed by [`ModelId`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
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
        let mut t = PerModel::from_fn(|m| m.index() * 10);
        t[ModelId::Dqn] += 1;
        assert_eq!(t.0, [0, 10, 21]);
    }
}
