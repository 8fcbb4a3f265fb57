//! The contract of every message, checked after decoding (and usable by a sender before it sends).
//!
//! A decoded message is only well-formed bytes; these checks make it safe to use: every array
//! length agrees with the declared shape (so the learner can slice without bounds panics), every
//! categorical value is in its table (so one-hot encodings cannot index out of range), every float
//! is finite and bounded (so one bad actor cannot poison training with a NaN), and the per-stream
//! bookkeeping (episode ids, auto-reset flags) obeys `BatchEnv`'s next-step auto-reset, which the
//! replay relies on to cut sequences at episode starts. The first broken rule is reported, naming
//! the field.

use obs::{End, Le, ObservationsView, PoseView, flags};

use crate::SCHEMA_VERSION;
pub use crate::keys::run_id;
use crate::limits::Limits;
use crate::messages::{
    Ack, ActorReport, Control, EpisodeSummary, ExperienceBatch, ExperienceView, WeightsMessage,
};
use crate::reject::Reject;
// The value tables of the record's columns ([`obs`]'s), as the byte values they bound.
const NUM_KINDS: u8 = obs::NUM_KINDS as u8;
const NUM_COLOURS: u8 = obs::NUM_COLOURS as u8;
const NUM_STATES: u8 = obs::NUM_STATES as u8;
const NUM_DIRECTIONS: u8 = obs::NUM_DIRECTIONS as u8;
const NUM_ACTIONS: u8 = obs::NUM_ACTIONS as u8;

/// Checks a schema version against [`SCHEMA_VERSION`].
pub fn schema(got: u16) -> Result<(), Reject> {
    if got == SCHEMA_VERSION { Ok(()) } else { Err(Reject::WrongSchema { got, want: SCHEMA_VERSION }) }
}

/// Checks a free-form label: 1..=`limits.max_string` bytes of printable ASCII without spaces.
fn label(field: &'static str, s: &str, limits: &Limits) -> Result<(), Reject> {
    if s.is_empty() || s.len() > limits.max_string {
        return Err(Reject::invalid(field, format!("{} bytes, want 1..={}", s.len(), limits.max_string)));
    }
    if let Some(c) = s.chars().find(|c| !c.is_ascii_graphic()) {
        return Err(Reject::invalid(field, format!("{c:?} is not printable ASCII")));
    }
    Ok(())
}

fn in_range<T: PartialOrd + std::fmt::Display>(
    field: &'static str,
    v: T,
    lo: T,
    hi: T,
) -> Result<(), Reject> {
    if v < lo || v > hi { Err(Reject::invalid(field, format!("{v}, want {lo}..={hi}"))) } else { Ok(()) }
}

/// `got == want`, else an error naming the shape `rows` × `per_row` (the text is made only then:
/// a valid message allocates nothing here).
fn length(field: &'static str, got: usize, want: usize, rows: &str, per_row: &str) -> Result<(), Reject> {
    if got == want {
        Ok(())
    } else {
        Err(Reject::invalid(field, format!("{got} elements, want {want} ({rows}{per_row})")))
    }
}

/// Every element below `n`.
fn below(field: &'static str, values: &[u8], n: u8) -> Result<(), Reject> {
    if values.iter().fold(0u8, |m, &v| m.max(v)) < n {
        return Ok(()); // the common case, branch-free
    }
    match values.iter().position(|&v| v >= n) {
        Some(i) => Err(Reject::invalid(field, format!("[{i}] = {}, want < {n}", values[i]))),
        None => Ok(()),
    }
}

/// Per-byte upper bounds of (object, colour, state) triples, 16 cells at a time.
const CELL_BOUNDS: [u8; 48] = {
    let mut t = [0u8; 48];
    let mut i = 0;
    while i < 48 {
        t[i] = [NUM_KINDS, NUM_COLOURS, NUM_STATES][i % 3];
        i += 1;
    }
    t
};

/// Every (object, colour, state) triple of a flat image array inside MiniGrid's tables.
fn image(field: &'static str, pixels: &[u8]) -> Result<(), Reject> {
    // The common case, a valid image, in a branch-free pass the compiler vectorises (48 bytes =
    // 16 cells against a repeating bound pattern); the slow search only runs to name the bad cell.
    let mut chunks = pixels.chunks_exact(48);
    let mut any_bad = false;
    for c in &mut chunks {
        any_bad |= c.iter().zip(&CELL_BOUNDS).fold(false, |acc, (&x, &bound)| acc | (x >= bound));
    }
    any_bad |= chunks.remainder().iter().zip(&CELL_BOUNDS).any(|(&x, &bound)| x >= bound);
    if !any_bad {
        return Ok(());
    }
    let bad = |c: &[u8]| c[0] >= NUM_KINDS || c[1] >= NUM_COLOURS || c[2] >= NUM_STATES;
    match pixels.chunks_exact(3).position(bad) {
        Some(i) => Err(Reject::invalid(
            field,
            format!(
                "cell {i} = {:?}, want object < {NUM_KINDS}, colour < {NUM_COLOURS}, state < {NUM_STATES}",
                &pixels[3 * i..3 * i + 3]
            ),
        )),
        None => Ok(()),
    }
}

fn finite(field: &'static str, values: Le<'_, f32>) -> Result<(), Reject> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Reject::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Checks an experience batch: header ranges, every array length against (E, T, vs, H), value
/// tables, finite bounded rewards, pose ranges, and the per-stream episode bookkeeping.
pub fn experience(b: &ExperienceBatch, limits: &Limits) -> Result<(), Reject> {
    experience_view(&b.view(), limits)
}

/// [`experience`] on a batch's fields where they lie (an owned batch's, or a received message's
/// as [`crate::parse_experience`] reads them).
pub fn experience_view(b: &ExperienceView<'_>, limits: &Limits) -> Result<(), Reject> {
    schema(b.schema)?;
    run_id(b.run_id)?;
    in_range("num_envs", b.num_envs, 1, limits.max_envs)?;
    in_range("steps", b.steps, 1, limits.max_steps)?;
    observations(&b.obs, b.obs_len(), "E*(T+1)", limits)?;
    length("action", b.action.len(), b.action_len(), "E*T", "")?;
    below("action", b.action, NUM_ACTIONS)?;
    streams(b)
}

/// Checks an observation record of `rows` rows (`shape` names them in error text): view side and
/// horizon, every column's length, value tables, finite bounded rewards, pose ranges and flags.
pub fn observations(
    o: &ObservationsView<'_>,
    rows: usize,
    shape: &str,
    limits: &Limits,
) -> Result<(), Reject> {
    in_range("view_size", o.view_size, 3, limits.max_view)?;
    if o.view_size.is_multiple_of(2) {
        return Err(Reject::invalid("view_size", format!("{} is even, views are odd", o.view_size)));
    }
    in_range("horizon", o.horizon, 1, limits.max_horizon)?;
    in_range("belief_dim", o.belief_dim, 0, limits.max_belief_dim)?;
    let (episode, ego_image, direction, reward, flags, ends) =
        (o.episode, o.ego_image, o.direction, o.reward, o.flags, o.end);
    let PoseView { vx, vy, heading, age } = o.leader;
    let (plan, leader_image, leader_pose) = (o.plan, o.leader_image, o.leader_pose);
    // Lengths first: everything below indexes by them. With the default limits the products stay
    // below 2^32; with any u16/u8 header they fit a 64-bit usize.
    let img = rows * o.image_len();
    length("episode", episode.len(), rows, shape, "")?;
    length("ego_image", ego_image.len(), img, shape, "*vs*vs*3")?;
    length("direction", direction.len(), rows, shape, "")?;
    length("reward", reward.len(), rows, shape, "")?;
    length("flags", flags.len(), rows, shape, "")?;
    length("end", ends.len(), rows, shape, "")?;
    length("leader_vx", vx.len(), rows, shape, "")?;
    length("leader_vy", vy.len(), rows, shape, "")?;
    length("leader_heading", heading.len(), rows, shape, "")?;
    length("leader_age", age.len(), rows, shape, "")?;
    length("plan", plan.len(), rows * o.horizon as usize, shape, "*H")?;
    length("leader_image", leader_image.len(), img, shape, "*vs*vs*3")?;
    length("leader_pose", leader_pose.len(), rows * 3, shape, "*3")?;
    length("belief", o.belief.len(), rows * o.belief_dim as usize, shape, "*belief_dim")?;

    image("ego_image", ego_image)?;
    image("leader_image", leader_image)?;
    below("direction", direction, NUM_DIRECTIONS)?;
    below("leader_heading", heading, NUM_DIRECTIONS)?;
    below("plan", plan, NUM_ACTIONS)?;
    checked(values_hold(o, limits), || values(o, limits))
}

/// `hold` (a branch-free pass over every element) says whether the detailed checks `explain` would
/// pass; they run only to name what broke. Debug builds (the test suite) run both on every message
/// and insist they agree.
fn checked(hold: bool, explain: impl FnOnce() -> Result<(), Reject>) -> Result<(), Reject> {
    if hold && !cfg!(debug_assertions) {
        return Ok(());
    }
    let detailed = explain();
    debug_assert_eq!(hold, detailed.is_ok(), "the fast pass and the detailed checks disagree: {detailed:?}");
    detailed
}

/// [`values`]'s rules, folded over every element without an early exit (so the compiler
/// vectorises them): true when all hold.
fn values_hold(o: &ObservationsView<'_>, limits: &Limits) -> bool {
    let ended = flags::TERMINATED | flags::TRUNCATED;
    let any = o.flags.iter().fold(0u8, |m, &f| m | f);
    let last_end = o.end.iter().fold(0u8, |m, &e| m.max(e));
    let mismatch = o
        .end
        .iter()
        .zip(o.flags)
        .fold(false, |bad, (&e, &f)| bad | ((e != End::Running.code()) != (f & ended != 0)));
    let belief = o.belief.iter().fold(false, |bad, p| bad | !(0.0..=1.0).contains(&p));
    let max_r = limits.max_abs_reward;
    let reward = o.reward.iter().fold(false, |bad, r| bad | !r.is_finite() | (r.abs() > max_r));
    let g = limits.max_grid;
    let pose = o.leader_pose.bytes().chunks_exact(12).fold(false, |bad, p| {
        let at = |k: usize| i32::from_le_bytes(p[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        let (x, y, dir) = (at(0), at(1), at(2));
        bad | (x < 0) | (x > g) | (y < 0) | (y > g) | (dir < 0) | (dir >= NUM_DIRECTIONS as i32)
    });
    let reach = g.saturating_mul(2).saturating_add(limits.max_view as i32);
    let far = |v: Le<'_, i16>| v.iter().fold(false, |bad, x| bad | ((x as i32).abs() > reach));
    let broken = [
        any & !flags::ALL != 0,
        End::from_code(last_end).is_none(),
        mismatch,
        o.belief_dim == 0 && any & flags::BELIEFS != 0,
        belief,
        reward,
        pose,
        far(o.leader.vx),
        far(o.leader.vy),
    ];
    !broken.contains(&true)
}

/// The per-element rules of [`observations`] after the shapes: flags, end codes, beliefs,
/// rewards, poses; the first broken one named.
fn values(o: &ObservationsView<'_>, limits: &Limits) -> Result<(), Reject> {
    let (reward, flags, ends, leader_pose) = (o.reward, o.flags, o.end, o.leader_pose);
    let (vx, vy) = (o.leader.vx, o.leader.vy);
    if let Some(i) = flags.iter().position(|&f| f & !flags::ALL != 0) {
        return Err(Reject::invalid("flags", format!("[{i}] = {:#04x} sets unknown bits", flags[i])));
    }
    let ended = flags::TERMINATED | flags::TRUNCATED;
    if let Some(i) = ends.iter().position(|&e| End::from_code(e).is_none()) {
        return Err(Reject::invalid("end", format!("[{i}] = {}, want < {}", ends[i], End::ALL.len())));
    }
    let code = End::Running.code();
    if let Some(i) = ends.iter().zip(flags).position(|(&e, &f)| (e != code) != (f & ended != 0)) {
        return Err(Reject::invalid(
            "end",
            format!(
                "[{i}] = {} ({}) but the flags say the episode {}",
                ends[i],
                End::from_code(ends[i]).expect("checked above"),
                if flags[i] & ended != 0 { "ended" } else { "goes on" }
            ),
        ));
    }
    if o.belief_dim == 0
        && let Some(i) = flags.iter().position(|&f| f & flags::BELIEFS != 0)
    {
        return Err(Reject::invalid("flags", format!("[{i}] sets BELIEFS but the record has belief_dim 0")));
    }
    finite("belief", o.belief)?;
    if let Some(i) = o.belief.iter().position(|p| !(0.0..=1.0).contains(&p)) {
        return Err(Reject::invalid(
            "belief",
            format!("[{i}] = {}, want a probability in [0, 1]", o.belief.get(i)),
        ));
    }
    finite("reward", reward)?;
    if let Some(i) = reward.iter().position(|r| r.abs() > limits.max_abs_reward) {
        return Err(Reject::invalid(
            "reward",
            format!("[{i}] = {}, want |r| <= {}", reward.get(i), limits.max_abs_reward),
        ));
    }
    for i in 0..leader_pose.len() / 3 {
        let p = [leader_pose.get(3 * i), leader_pose.get(3 * i + 1), leader_pose.get(3 * i + 2)];
        let ok = (0..=limits.max_grid).contains(&p[0])
            && (0..=limits.max_grid).contains(&p[1])
            && (0..NUM_DIRECTIONS as i32).contains(&p[2]);
        if !ok {
            return Err(Reject::invalid(
                "leader_pose",
                format!("observation {i} = {p:?}, want x, y in 0..={} and dir < 4", limits.max_grid),
            ));
        }
    }
    // The estimate is relative to the follower, whose view may sit anywhere on the grid.
    let reach = limits.max_grid.saturating_mul(2).saturating_add(limits.max_view as i32);
    for (field, v) in [("leader_vx", vx), ("leader_vy", vy)] {
        if let Some(i) = v.iter().position(|x| (x as i32).abs() > reach) {
            return Err(Reject::invalid(field, format!("[{i}] = {}, want |v| <= {reach}", v.get(i))));
        }
    }
    Ok(())
}

/// The next-step auto-reset bookkeeping of each stream (see `gridworld::task::batch`).
fn streams(b: &ExperienceView<'_>) -> Result<(), Reject> {
    checked(streams_hold(b), || streams_explained(b))
}

/// [`streams_explained`]'s rules folded over every observation: true when all hold.
fn streams_hold(b: &ExperienceView<'_>) -> bool {
    let t1 = b.steps as usize + 1;
    let ended = flags::TERMINATED | flags::TRUNCATED;
    let each = b.obs.flags.iter().fold(false, |bad, &f| {
        let first = f & flags::IS_FIRST != 0;
        bad | (first & (f & ended != 0)) | ((f & flags::VISIBLE != 0) & (f & flags::KNOWN == 0))
    });
    let mut bad = each;
    // per stream, each observation after the first against the one before it (the lengths were
    // checked: E·(T+1) flags and ids)
    let id = |c: &[u8]| u64::from_le_bytes(c.try_into().expect("8 bytes"));
    for (fl, ids) in b.obs.flags.chunks_exact(t1).zip(b.obs.episode.bytes().chunks_exact(8 * t1)) {
        let pairs = ids.chunks_exact(8).zip(ids[8..].chunks_exact(8));
        for (w, (before, now)) in fl.windows(2).zip(pairs) {
            let first = w[1] & flags::IS_FIRST != 0;
            bad |= ((w[0] & ended != 0) & !first) | (first != (id(now) != id(before)));
        }
    }
    !bad
}

/// The stream rules, the first broken one named.
fn streams_explained(b: &ExperienceView<'_>) -> Result<(), Reject> {
    let t1 = b.steps as usize + 1;
    let (fl, episode) = (b.obs.flags, b.obs.episode);
    let ended = flags::TERMINATED | flags::TRUNCATED;
    for env in 0..b.num_envs as usize {
        for t in 0..t1 {
            let i = env * t1 + t;
            let f = fl[i];
            let first = f & flags::IS_FIRST != 0;
            if first && f & ended != 0 {
                return Err(Reject::invalid(
                    "flags",
                    format!("env {env}, t {t}: IS_FIRST together with TERMINATED/TRUNCATED"),
                ));
            }
            if f & flags::VISIBLE != 0 && f & flags::KNOWN == 0 {
                return Err(Reject::invalid("flags", format!("env {env}, t {t}: VISIBLE without KNOWN")));
            }
            if t == 0 {
                continue;
            }
            if fl[i - 1] & ended != 0 && !first {
                return Err(Reject::invalid(
                    "flags",
                    format!("env {env}, t {t}: the episode ended at t-1, so t must be IS_FIRST"),
                ));
            }
            let (id, before) = (episode.get(i), episode.get(i - 1));
            if first != (id != before) {
                return Err(Reject::invalid(
                    "episode",
                    format!(
                        "env {env}, t {t}: id {id} after {before}, but it must change exactly at IS_FIRST (is {})",
                        if first { "set" } else { "clear" }
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Checks a weights message (its model is known by construction: the decoder refuses unknown
/// variants): version >= 1, a label-like architecture hash, and a
/// safetensors payload whose header length fits inside it.
pub fn weights(w: &WeightsMessage, limits: &Limits) -> Result<(), Reject> {
    schema(w.schema)?;
    run_id(&w.run_id)?;
    if w.version == 0 {
        return Err(Reject::invalid("version", "0, weights versions start at 1"));
    }
    label("arch_hash", &w.arch_hash, limits)?;
    safetensors(&w.safetensors, limits)
}

/// A safetensors file starts with an 8-byte little-endian header length n, then n bytes of JSON
/// (an object), then the tensor data.
fn safetensors(bytes: &[u8], limits: &Limits) -> Result<(), Reject> {
    let field = "safetensors";
    if bytes.len() > limits.max_weights_bytes {
        return Err(Reject::invalid(
            field,
            format!("{} bytes, over {}", bytes.len(), limits.max_weights_bytes),
        ));
    }
    let Some((head, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(Reject::invalid(
            field,
            format!("{} bytes, too short for the 8-byte header length", bytes.len()),
        ));
    };
    let n = u64::from_le_bytes(*head);
    if n == 0 || n > rest.len() as u64 {
        return Err(Reject::invalid(
            field,
            format!("header length {n}, want 1..={} (the bytes after it)", rest.len()),
        ));
    }
    if rest[0] != b'{' {
        return Err(Reject::invalid(field, format!("header starts with {:#04x}, not '{{'", rest[0])));
    }
    Ok(())
}

/// Checks an actor report (either variant).
pub fn report(r: &ActorReport, limits: &Limits) -> Result<(), Reject> {
    schema(r.schema())?;
    run_id(r.run_id())?;
    match r {
        // Its condition is typed: a variant index that is none is a decode error already.
        ActorReport::Hello { num_envs, .. } => in_range("num_envs", *num_envs, 1, limits.max_envs),
        ActorReport::Stats { steps_per_second, finished, .. } => {
            finite("steps_per_second", Le::of(std::slice::from_ref(steps_per_second)))?;
            if *steps_per_second < 0.0 {
                return Err(Reject::invalid("steps_per_second", format!("{steps_per_second} < 0")));
            }
            if finished.len() > limits.max_finished {
                return Err(Reject::invalid(
                    "finished",
                    format!("{} summaries, want at most {}", finished.len(), limits.max_finished),
                ));
            }
            finished.iter().enumerate().try_for_each(|(i, s)| summary(i, s, limits))
        }
    }
}

fn summary(i: usize, s: &EpisodeSummary, limits: &Limits) -> Result<(), Reject> {
    if s.env >= limits.max_envs {
        return Err(Reject::invalid(
            "finished.env",
            format!("[{i}] = {}, want < {}", s.env, limits.max_envs),
        ));
    }
    if !s.episode_return.is_finite() {
        return Err(Reject::NonFinite { field: "finished.episode_return", index: i });
    }
    if s.length == 0 {
        return Err(Reject::invalid(
            "finished.length",
            format!("[{i}] = 0, episodes last at least one step"),
        ));
    }
    if End::from_code(s.end).is_none_or(|e| e == End::Running) {
        let codes = End::ALL.len();
        return Err(Reject::invalid("finished.end", format!("[{i}] = {}, want 1..{codes}", s.end)));
    }
    Ok(())
}

/// Checks a control message.
pub fn control(c: &Control, _limits: &Limits) -> Result<(), Reject> {
    schema(c.schema)?;
    run_id(&c.run_id)
}

/// Checks an acknowledgement (its numbers are any `u64`).
pub fn ack(a: &Ack, _limits: &Limits) -> Result<(), Reject> {
    schema(a.schema)?;
    run_id(&a.run_id)
}

#[cfg(test)]
mod tests;
