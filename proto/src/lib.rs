//! Every message of the actor–learner system, its schema version, the codec, validation and key
//! expressions (SPEC §6). No libtorch, no network: the actor, the learner and tools all speak
//! through this crate, so one place decides what travels and what a receiver accepts.
//!
//! * [`messages`]: the data types ([`ExperienceBatch`], [`WeightsMessage`], [`ActorReport`],
//!   [`Control`]).
//! * [`codec`]: bincode-format encoding with wincode, and bounded, validating decoders that turn
//!   any input into a value or a [`Reject`], never a panic or an oversized allocation.
//! * [`validate`]: each message's contract (shapes, value tables, finite numbers, schema version).
//! * [`keys`]: the Zenoh key expressions under `mindbridge/<run>/`.
//! * [`sample`]: valid example messages for tests and benchmarks.

pub mod codec;
pub mod keys;
pub mod messages;
mod reject;
pub mod sample;
pub mod validate;

pub use codec::{
    Limits, Message, REASON_UNKNOWN_ACTOR, REASON_WRONG_RUN, REJECT_REASONS, Reject, decode_control,
    decode_experience, decode_report, decode_weights, encode, encode_into, encoded_len,
};
pub use keys::{CTL_ALL, Keys, MODELS, actor_from_key, ctl_target_from_key, model_from_key};
pub use messages::{
    ActorReport, BatchShape, Control, ControlCommand, END_REASONS, EpisodeSummary, ExperienceBatch,
    WeightVersions, WeightsMessage, flags,
};

/// Version of the wire schema. Bump it on any change to a message's fields, their order or types;
/// receivers reject every other version ([`Reject::WrongSchema`]).
pub const SCHEMA_VERSION: u16 = 1;
