//! The bounded codec: the one module that touches `wincode`.
//!
//! **Wire format.** bincode's legacy layout (bincode 1.x, and 2.x's `legacy()` config), which is
//! wincode's default configuration: integers and floats fixed-width little-endian, `String` and
//! `Vec` as a `u64` little-endian length then the elements, structs as their fields in order, enums
//! as a `u32` little-endian variant index then the variant's fields. Python's or anyone's bincode
//! reader can parse it from the struct definitions alone.
//!
//! **Bounded decoding.** Every `decode_*` runs the same steps, each one a distinct [`Reject`]:
//!
//! 1. input longer than the applicable [`Limits`] byte cap → `TooLarge`, before looking inside;
//! 2. the leading schema version peeked and compared first → `WrongSchema`, so a message of another
//!    version is reported as such even if the rest no longer parses under this layout;
//! 3. the decode itself → `Malformed`. No allocation is sized by an untrusted length beyond the
//!    input: wincode reads from a slice and, for fixed-size elements (all of ours), checks that
//!    `len × element size` bytes remain *before* it allocates the vector; strings are borrowed and
//!    UTF-8-checked before they are copied. On top of that the decode configuration caps any single
//!    sequence at [`MAX_SEQUENCE_BYTES`] (wincode's compile-time preallocation limit);
//! 4. leftover bytes → `TrailingBytes`;
//! 5. the message's contract ([`crate::validate`]) → `Invalid` / `NonFinite`.
//!
//! **Reading an experience batch where it lies.** [`parse_experience`] runs the same steps on an
//! experience batch without decoding it: it walks the layout once, keeping each column as a
//! borrowed slice of the input ([`ExperienceView`]; wider scalars as little-endian bytes,
//! [`obs::Le`]), and validates those. The learner stores a received batch from it with one copy
//! of each row into its replay and no allocation per message. It reads exactly the layout wincode
//! writes and rejects what [`decode_experience`] rejects, with the same [`Reject`] kind; the tests
//! and the `experience` fuzz target hold the two to that.

use wincode::config::{Configuration, PREALLOCATION_SIZE_LIMIT_DISABLED};
use wincode::{SchemaRead, SchemaWrite};

use crate::PerModel;
pub use crate::limits::Limits;
use crate::messages::{
    Ack, ActorReport, Control, ExperienceBatch, ExperienceView, WeightVersions, WeightsMessage,
};
pub use crate::reject::Reject;
use crate::validate;
use obs::{Le, ObservationsView, PoseView};

/// Largest single sequence (vector or string, in decoded bytes) any decode will allocate, whatever
/// [`Limits`] says: wincode's preallocation limit is a compile-time constant, so it is the ceiling
/// above the run-time byte caps, which are the limits that normally bind.
pub const MAX_SEQUENCE_BYTES: usize = 256 << 20;

/// Decoding configuration: bincode legacy layout, sequences capped at [`MAX_SEQUENCE_BYTES`].
type DecodeConfig = Configuration<true, MAX_SEQUENCE_BYTES>;
/// Encoding configuration: the same layout, no cap (we trust what we send; the receiver bounds it).
type EncodeConfig = Configuration<true, PREALLOCATION_SIZE_LIMIT_DISABLED>;

mod sealed {
    pub trait Sealed {}
}

/// A top-level message of the system: something [`encode`] can put on the wire.
pub trait Message: sealed::Sealed {
    /// The type's name, for error text.
    const NAME: &'static str;

    /// Appends the encoding of `self` to `buf` (use [`encode`] / [`encode_into`]).
    #[doc(hidden)]
    fn append_to(&self, buf: &mut Vec<u8>);

    /// Length of the encoding of `self`, in bytes.
    #[doc(hidden)]
    fn wire_len(&self) -> usize;
}

macro_rules! message {
    ($ty:ty) => {
        impl sealed::Sealed for $ty {}

        impl Message for $ty {
            const NAME: &'static str = stringify!($ty);

            fn append_to(&self, buf: &mut Vec<u8>) {
                buf.reserve(self.wire_len());
                <$ty as SchemaWrite<EncodeConfig>>::write(&mut *buf, self)
                    .expect("writing a message into a Vec cannot fail (no size cap on encode)");
            }

            fn wire_len(&self) -> usize {
                <$ty as SchemaWrite<EncodeConfig>>::size_of(self)
                    .expect("sizing a message cannot fail (no size cap on encode)")
            }
        }
    };
}

message!(ExperienceBatch);
message!(WeightsMessage);
message!(ActorReport);
message!(Control);
message!(Ack);

/// Encodes a message into a new buffer of exactly its length.
pub fn encode<T: Message>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::new();
    msg.append_to(&mut buf);
    buf
}

/// Encodes a message into `buf`, replacing its contents and reusing its capacity.
pub fn encode_into<T: Message>(msg: &T, buf: &mut Vec<u8>) {
    buf.clear();
    msg.append_to(buf);
}

/// Length of a message's encoding, in bytes (without encoding it).
pub fn encoded_len<T: Message>(msg: &T) -> usize {
    msg.wire_len()
}

/// Decodes and validates an experience batch (cap: `limits.max_message_bytes`).
pub fn decode_experience(bytes: &[u8], limits: &Limits) -> Result<ExperienceBatch, Reject> {
    let b: ExperienceBatch = decode_bounded(bytes, limits.max_message_bytes, 0)?;
    validate::experience(&b, limits)?;
    Ok(b)
}

/// Reads and validates an experience batch where it lies (cap: `limits.max_message_bytes`): the
/// same checks and outcome as [`decode_experience`], columns borrowed from `bytes`.
pub fn parse_experience<'a>(bytes: &'a [u8], limits: &Limits) -> Result<ExperienceView<'a>, Reject> {
    admit(bytes, limits.max_message_bytes, 0, ExperienceBatch::NAME)?;
    let mut r = Reader(bytes);
    let b = r.experience().map_err(|e| Reject::Malformed(format!("{}: {e}", ExperienceBatch::NAME)))?;
    all_read(r.0)?;
    validate::experience_view(&b, limits)?;
    Ok(b)
}

/// The layout of [`ExperienceBatch`] read in place (bincode legacy: fixed-width little-endian
/// scalars, sequences as a `u64` length then the elements), in field order.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if n > self.0.len() {
            return Err(format!("{what}: needs {n} bytes, {} remain", self.0.len()));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn scalar<T: obs::Scalar>(&mut self, what: &str) -> Result<T, String> {
        Ok(T::from_le(self.take(size_of::<T>(), what)?))
    }

    /// A sequence of `T`: its `u64` length, then its elements' bytes.
    fn seq<T: obs::Scalar>(&mut self, what: &str) -> Result<Le<'a, T>, String> {
        let len: u64 = self.scalar(what)?;
        let bytes =
            len.checked_mul(size_of::<T>() as u64).filter(|&n| n <= MAX_SEQUENCE_BYTES as u64).ok_or_else(
                || format!("{what}: {len} elements exceed the {MAX_SEQUENCE_BYTES}-byte sequence cap"),
            )?;
        Ok(Le::new(self.take(bytes as usize, what)?).expect("a whole number of elements"))
    }

    fn bytes(&mut self, what: &str) -> Result<&'a [u8], String> {
        Ok(self.seq::<u8>(what)?.bytes())
    }

    fn experience(&mut self) -> Result<ExperienceView<'a>, String> {
        let schema = self.scalar("schema")?;
        let run_id = std::str::from_utf8(self.bytes("run_id")?).map_err(|e| format!("run_id: {e}"))?;
        let actor_id = self.scalar("actor_id")?;
        let seq = self.scalar("seq")?;
        let behaviour: WeightVersions =
            PerModel([self.scalar("behaviour")?, self.scalar("behaviour")?, self.scalar("behaviour")?]);
        let num_envs = self.scalar("num_envs")?;
        let steps = self.scalar("steps")?;
        let obs = ObservationsView {
            view_size: self.scalar("view_size")?,
            horizon: self.scalar("horizon")?,
            episode: self.seq("episode")?,
            ego_image: self.bytes("ego_image")?,
            direction: self.bytes("direction")?,
            reward: self.seq("reward")?,
            flags: self.bytes("flags")?,
            end: self.bytes("end")?,
            leader: PoseView {
                vx: self.seq("leader.vx")?,
                vy: self.seq("leader.vy")?,
                heading: self.bytes("leader.heading")?,
                age: self.seq("leader.age")?,
            },
            plan: self.bytes("plan")?,
            leader_image: self.bytes("leader_image")?,
            leader_pose: self.seq("leader_pose")?,
            belief_dim: self.scalar("belief_dim")?,
            belief: self.seq("belief")?,
        };
        let action = self.bytes("action")?;
        Ok(ExperienceView { schema, run_id, actor_id, seq, behaviour, num_envs, steps, obs, action })
    }
}

/// Decodes and validates a weights message (cap: `limits.max_weights_bytes`).
pub fn decode_weights(bytes: &[u8], limits: &Limits) -> Result<WeightsMessage, Reject> {
    let w: WeightsMessage = decode_bounded(bytes, limits.max_weights_bytes, 0)?;
    validate::weights(&w, limits)?;
    Ok(w)
}

/// Decodes and validates an actor report (cap: `limits.max_message_bytes`). Its schema version
/// follows the 4-byte variant tag.
pub fn decode_report(bytes: &[u8], limits: &Limits) -> Result<ActorReport, Reject> {
    let r: ActorReport = decode_bounded(bytes, limits.max_message_bytes, 4)?;
    validate::report(&r, limits)?;
    Ok(r)
}

/// Decodes and validates a control message (cap: `limits.max_message_bytes`).
pub fn decode_control(bytes: &[u8], limits: &Limits) -> Result<Control, Reject> {
    let c: Control = decode_bounded(bytes, limits.max_message_bytes, 0)?;
    validate::control(&c, limits)?;
    Ok(c)
}

/// Decodes and validates an acknowledgement (cap: `limits.max_message_bytes`).
pub fn decode_ack(bytes: &[u8], limits: &Limits) -> Result<Ack, Reject> {
    let a: Ack = decode_bounded(bytes, limits.max_message_bytes, 0)?;
    validate::ack(&a, limits)?;
    Ok(a)
}

/// Steps 1–4 of the module doc; `schema_at` is the byte offset of the `u16` schema version.
fn decode_bounded<T>(bytes: &[u8], max: usize, schema_at: usize) -> Result<T, Reject>
where
    T: Message + for<'de> SchemaRead<'de, DecodeConfig, Dst = T>,
{
    admit(bytes, max, schema_at, T::NAME)?;
    let mut rest = bytes;
    let value = <T as SchemaRead<'_, DecodeConfig>>::get(&mut rest)
        .map_err(|e| Reject::Malformed(format!("{}: {e}", T::NAME)))?;
    all_read(rest)?;
    Ok(value)
}

/// Steps 1 and 2 of the module doc: the byte cap, then the schema version at `schema_at`.
fn admit(bytes: &[u8], max: usize, schema_at: usize, name: &str) -> Result<(), Reject> {
    if bytes.len() > max {
        return Err(Reject::TooLarge { len: bytes.len(), max });
    }
    let Some(&[lo, hi]) = bytes.get(schema_at..schema_at + 2) else {
        return Err(Reject::Malformed(format!(
            "{name}: {} bytes is too short to hold the schema version at offset {schema_at}",
            bytes.len()
        )));
    };
    validate::schema(u16::from_le_bytes([lo, hi]))
}

/// Step 4: nothing may follow the message.
fn all_read(rest: &[u8]) -> Result<(), Reject> {
    if rest.is_empty() { Ok(()) } else { Err(Reject::TrailingBytes(rest.len())) }
}

#[cfg(test)]
mod tests;
