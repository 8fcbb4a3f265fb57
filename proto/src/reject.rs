//! Why a received message was refused.
//!
//! A receiver never crashes on bad input: it counts the rejection under [`Reject::reason`] (a
//! bounded metric label) and logs the full text once per reason and peer.

use thiserror::Error;

/// Why a message was refused, as a bounded metric label: the first six come from the decoders
/// and validators of this crate, the last two from a receiver that checked a well-formed message
/// against itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RejectReason {
    /// Over the byte limit.
    TooLarge,
    /// Not an encoding of the expected message.
    Malformed,
    /// Bytes left over after the message.
    TrailingBytes,
    /// Another schema version.
    WrongSchema,
    /// A field breaks the contract.
    Invalid,
    /// A NaN or an infinity.
    NonFinite,
    /// A well-formed message of another run.
    WrongRun,
    /// A well-formed message from an actor the receiver does not admit.
    UnknownActor,
}

impl RejectReason {
    /// Every reason, in the order above.
    pub const ALL: [RejectReason; 8] = [
        RejectReason::TooLarge,
        RejectReason::Malformed,
        RejectReason::TrailingBytes,
        RejectReason::WrongSchema,
        RejectReason::Invalid,
        RejectReason::NonFinite,
        RejectReason::WrongRun,
        RejectReason::UnknownActor,
    ];

    /// The metric label (`reason="…"`).
    pub fn label(self) -> &'static str {
        match self {
            RejectReason::TooLarge => "too_large",
            RejectReason::Malformed => "malformed",
            RejectReason::TrailingBytes => "trailing_bytes",
            RejectReason::WrongSchema => "wrong_schema",
            RejectReason::Invalid => "invalid",
            RejectReason::NonFinite => "non_finite",
            RejectReason::WrongRun => "wrong_run",
            RejectReason::UnknownActor => "unknown_actor",
        }
    }

    /// The reason whose label is `label`.
    pub fn parse(label: &str) -> Option<RejectReason> {
        RejectReason::ALL.into_iter().find(|r| r.label() == label)
    }
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.label())
    }
}

/// A message refused by a decoder or validator.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum Reject {
    /// The encoded message is longer than the receiver accepts; nothing was decoded.
    #[error("message of {len} bytes is over the {max}-byte limit: send smaller batches or raise the limit")]
    TooLarge {
        /// Length of the input.
        len: usize,
        /// The applicable limit.
        max: usize,
    },
    /// The bytes are not an encoding of the expected message type (cut short, bad tag, bad UTF-8,
    /// a length beyond the input, ...).
    #[error("malformed message: {0}")]
    Malformed(String),
    /// The message decoded but bytes were left over.
    #[error("{0} bytes left over after the message: sender and receiver disagree on the layout")]
    TrailingBytes(usize),
    /// The sender speaks another schema version.
    #[error("schema version {got}, this build speaks {want}: run the same mindbridge build everywhere")]
    WrongSchema {
        /// The version in the message.
        got: u16,
        /// [`crate::SCHEMA_VERSION`].
        want: u16,
    },
    /// A field breaks a rule of the message's contract.
    #[error("invalid `{field}`: {why}")]
    Invalid {
        /// Name of the offending field.
        field: &'static str,
        /// What was wrong, with the index and value where one applies.
        why: String,
    },
    /// A float field holds a NaN or an infinity.
    #[error("`{field}`[{index}] is not finite")]
    NonFinite {
        /// Name of the offending field.
        field: &'static str,
        /// Index of the first non-finite element (0 for a scalar).
        index: usize,
    },
    /// (Receiver) a well-formed message of another run.
    #[error("message of run {got:?}, this is run {want:?}: is the sender's config this run's?")]
    WrongRun {
        /// The run id in the message.
        got: String,
        /// The receiver's run id.
        want: String,
    },
    /// (Receiver) a well-formed message from an actor the receiver does not admit: published on
    /// another actor's key, or an id above the receiver's limit.
    #[error("message of actor {actor} on the key of {key:?} (highest admitted id {max})")]
    UnknownActor {
        /// The actor id in the message.
        actor: u32,
        /// The actor id of the key it came on, if the key names one.
        key: Option<u32>,
        /// The highest actor id the receiver admits.
        max: u32,
    },
}

impl Reject {
    /// Why, as a bounded metric label.
    pub fn reason(&self) -> RejectReason {
        match self {
            Reject::TooLarge { .. } => RejectReason::TooLarge,
            Reject::Malformed(_) => RejectReason::Malformed,
            Reject::TrailingBytes(_) => RejectReason::TrailingBytes,
            Reject::WrongSchema { .. } => RejectReason::WrongSchema,
            Reject::Invalid { .. } => RejectReason::Invalid,
            Reject::NonFinite { .. } => RejectReason::NonFinite,
            Reject::WrongRun { .. } => RejectReason::WrongRun,
            Reject::UnknownActor { .. } => RejectReason::UnknownActor,
        }
    }

    /// Shorthand for [`Reject::Invalid`].
    pub fn invalid(field: &'static str, why: impl Into<String>) -> Reject {
        Reject::Invalid { field, why: why.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_are_distinct_and_listed() {
        let all = [
            Reject::TooLarge { len: 2, max: 1 },
            Reject::Malformed("x".into()),
            Reject::TrailingBytes(1),
            Reject::WrongSchema { got: 2, want: 1 },
            Reject::invalid("f", "y"),
            Reject::NonFinite { field: "f", index: 0 },
            Reject::WrongRun { got: "a".into(), want: "b".into() },
            Reject::UnknownActor { actor: 3, key: Some(4), max: 10 },
        ];
        let reasons: Vec<_> = all.iter().map(Reject::reason).collect();
        assert_eq!(reasons, RejectReason::ALL[..8]);
        let mut labels: Vec<_> = RejectReason::ALL.iter().map(|r| r.label()).collect();
        labels.sort_unstable();
        labels.dedup();
        assert_eq!(labels.len(), RejectReason::ALL.len());
        for r in RejectReason::ALL {
            assert_eq!(RejectReason::parse(r.label()), Some(r));
        }
    }

    #[test]
    fn messages_name_the_problem() {
        let e = Reject::invalid("view_size", "4 is even");
        assert_eq!(e.to_string(), "invalid `view_size`: 4 is even");
        let e = Reject::NonFinite { field: "reward", index: 7 };
        assert_eq!(e.to_string(), "`reward`[7] is not finite");
        assert!(Reject::WrongSchema { got: 9, want: 1 }.to_string().contains("schema version 9"));
    }
}
