//! Every message of the actor–learner system, its schema version, the codec, validation and key
//! expressions (SPEC §6). No libtorch, no network: the actor, the learner and tools all speak
//! through this crate, so one place decides what travels and what a receiver accepts.
//!
//! * [`messages`]: the data types ([`ExperienceBatch`], [`WeightsMessage`], [`ActorReport`],
//!   [`Control`], [`Ack`]).
//! * [`codec`]: bincode-format encoding with wincode, and bounded, validating decoders that turn
//!   any input into a value or a [`Reject`], never a panic or an oversized allocation.
//! * [`validate`]: each message's contract (shapes, value tables, finite numbers, schema version).
//! * [`keys`]: the Zenoh key expressions under `mindbridge/<run>/`.
//! * [`sample`]: valid example messages for tests and benchmarks.

//! * [`model`]: [`ModelId`], the identity of each model whose weights travel, and [`Condition`],
//!   the belief condition a run acts under.
//! * [`limits`]: [`Limits`], the bounds a receiver applies.
//!
//! Module dependencies run one way: `reject`, `limits`, `model` → `keys` → `messages` →
//! `validate` → `codec`.

pub mod codec;
pub mod keys;
pub mod limits;
pub mod messages;
pub mod model;
mod reject;
pub mod sample;
pub mod validate;

pub use codec::{
    Message, decode_ack, decode_control, decode_experience, decode_report, decode_weights, encode,
    encode_into, encoded_len, parse_experience,
};
pub use keys::{CTL_ALL, CtlTarget, Keys, actor_from_key, ctl_target_from_key, model_from_key};
pub use limits::Limits;
pub use messages::{
    Ack, ActorReport, BatchShape, Control, ControlCommand, EpisodeSummary, ExperienceBatch, ExperienceView,
    WeightVersions, WeightsMessage,
};
pub use model::{Condition, ModelId, PerModel, UnknownCondition};
pub use obs::{Observations, ObservationsView, RelativePose, flags};
pub use reject::{Reject, RejectReason};

/// Version of the wire schema. Bump it on any change to a message's fields, their order or types;
/// receivers reject every other version ([`Reject::WrongSchema`]). 2: `WeightsMessage::model` is a
/// [`ModelId`] variant index instead of a string. 3: observations carry an `end` code column and
/// optional per-row beliefs (`belief_dim`, `belief`). 4: an actor's `Hello` carries its
/// [`Condition`] typed (a variant index) instead of a free label. 5: acknowledged delivery: the
/// learner's [`Ack`], `Hello::next_seq` and `Stats::resend_from`.
pub const SCHEMA_VERSION: u16 = 5;
