//! Why a received message was refused.
//!
//! A receiver never crashes on bad input: it counts the rejection under [`Reject::reason`] (a
//! bounded metric label) and logs the full text once per reason and peer.

use thiserror::Error;

/// Every metric label a rejection can carry: the six of [`Reject::reason`], then two set by the
/// receiver itself after a message decoded and validated ("wrong_run": its run id is not this
/// run's; "unknown_actor": its actor is not one the receiver admits).
pub const REJECT_REASONS: [&str; 8] = [
    "too_large",
    "malformed",
    "trailing_bytes",
    "wrong_schema",
    "invalid",
    "non_finite",
    REASON_WRONG_RUN,
    REASON_UNKNOWN_ACTOR,
];

/// Label, set by the receiver, for a well-formed message of another run.
pub const REASON_WRONG_RUN: &str = "wrong_run";

/// Label, set by the receiver, for a well-formed message from an actor it does not admit.
pub const REASON_UNKNOWN_ACTOR: &str = "unknown_actor";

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
}

impl Reject {
    /// The bounded metric label of this rejection: one of the first six [`REJECT_REASONS`].
    pub fn reason(&self) -> &'static str {
        match self {
            Reject::TooLarge { .. } => REJECT_REASONS[0],
            Reject::Malformed(_) => REJECT_REASONS[1],
            Reject::TrailingBytes(_) => REJECT_REASONS[2],
            Reject::WrongSchema { .. } => REJECT_REASONS[3],
            Reject::Invalid { .. } => REJECT_REASONS[4],
            Reject::NonFinite { .. } => REJECT_REASONS[5],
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
        ];
        let reasons: Vec<_> = all.iter().map(Reject::reason).collect();
        assert_eq!(reasons, REJECT_REASONS[..6]);
        let mut sorted = REJECT_REASONS.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), REJECT_REASONS.len());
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
