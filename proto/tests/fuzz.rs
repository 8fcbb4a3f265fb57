//! Deterministic fuzzing of every decoder: whatever the bytes, a decode returns `Ok` or `Err`, never
//! panics, and never makes an allocation sized by an untrusted length.
//!
//! A counting global allocator records, per thread, the largest single allocation; every decode
//! must stay under 2 × its input length + 64 KiB (the decoded message itself is at most about the
//! input's size). Inputs: truncations at every length, every single-bit flip of the small messages,
//! random multi-bit flips, huge length prefixes (2^40, u64::MAX, ...) written over each length field,
//! random bytes behind a valid schema prefix, and random edits of valid messages. Any input that
//! decodes must also be the canonical encoding of what it decoded to, and the in-place reader of
//! experience batches (`parse_experience`) must agree with the decoder on every input, allocating
//! nothing beyond its error text.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Instant;

use proto::{
    ActorReport, BatchShape, ControlCommand, Limits, Message, ModelId, Reject, WeightsMessage, decode_ack,
    decode_control, decode_experience, decode_report, decode_weights, encode, parse_experience, sample,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct PeakAlloc;

thread_local! {
    // Const-initialised and without a destructor: safe to touch from inside the allocator.
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = PEAK.try_with(|p| p.set(p.get().max(size)));
}

// SAFETY: forwards every call to `System` unchanged; only records sizes.
unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

/// Runs `f` and returns its result with the largest single allocation it made on this thread.
fn largest_allocation<R>(f: impl FnOnce() -> R) -> (R, usize) {
    PEAK.with(|p| p.set(0));
    let r = f();
    (r, PEAK.with(Cell::get))
}

fn allowed(input: &[u8]) -> usize {
    2 * input.len() + (64 << 10)
}

/// Decodes with one decoder under the allocation bound; an accepted input must be canonical.
fn check_one<T: Message>(input: &[u8], decode: impl FnOnce(&[u8]) -> Result<T, Reject>) -> bool {
    let (result, peak) = largest_allocation(|| decode(input));
    assert!(
        peak <= allowed(input),
        "a decode of {} bytes made a {peak}-byte allocation: {:?}",
        input.len(),
        result.as_ref().err()
    );
    match result {
        Ok(msg) => {
            assert_eq!(encode(&msg), input, "accepted bytes are not the canonical encoding");
            true
        }
        Err(_) => false,
    }
}

/// `parse_experience` reads what `decode_experience` decodes and rejects what it rejects, with the
/// same rejection (a malformed input's text may differ: the two walk the layout differently), and
/// allocates only for an error's text.
fn parse_agrees(input: &[u8], l: &Limits) {
    let (parsed, peak) = largest_allocation(|| parse_experience(input, l).map(|v| v.to_owned()));
    match (decode_experience(input, l), parsed) {
        (Ok(decoded), Ok(parsed)) => {
            assert_eq!(parsed, decoded, "the in-place reader reads another batch");
            assert!(peak <= allowed(input));
        }
        (Err(Reject::Malformed(_)), Err(Reject::Malformed(_))) => {}
        (Err(a), Err(b)) => assert_eq!(a, b, "the in-place reader rejects otherwise"),
        (a, b) => panic!("the decoder says {:?}, the in-place reader {:?}", a.map(|_| ()), b.map(|_| ())),
    }
    let (r, peak) = largest_allocation(|| parse_experience(input, l).is_ok());
    assert!(!r || peak == 0, "an accepted parse allocated {peak} bytes");
}

struct Fuzz {
    rng: ChaCha8Rng,
    limits: Limits,
    cases: usize,
    accepted: usize,
}

impl Fuzz {
    fn new(seed: u64) -> Fuzz {
        Fuzz { rng: ChaCha8Rng::seed_from_u64(seed), limits: Limits::default(), cases: 0, accepted: 0 }
    }

    /// One case: the input through all five decoders (a message of one type sent where another is
    /// expected is an input too).
    /// Runs every decoder on `input`; returns which message type accepted it (0 experience,
    /// 1 weights, 2 report, 3 control), if any.
    fn case(&mut self, input: &[u8]) -> Option<usize> {
        let l = self.limits;
        let ok = [
            check_one(input, |b| decode_experience(b, &l)),
            check_one(input, |b| decode_weights(b, &l)),
            check_one(input, |b| decode_report(b, &l)),
            check_one(input, |b| decode_control(b, &l)),
            check_one(input, |b| decode_ack(b, &l)),
        ];
        assert!(ok.iter().filter(|&&k| k).count() <= 1, "one input decoded as two message types");
        parse_agrees(input, &l);
        self.cases += 1;
        self.accepted += ok.iter().any(|&k| k) as usize;
        ok.iter().position(|&k| k)
    }

    fn index(&mut self, len: usize) -> usize {
        self.rng.random_range(0..len.max(1))
    }

    /// A random edit: overwrite, insert, delete, duplicate, an interesting byte, a huge u64.
    fn mutate(&mut self, bytes: &mut Vec<u8>, other: &[u8]) {
        for _ in 0..self.rng.random_range(1..=4) {
            let at = self.index(bytes.len());
            match self.rng.random_range(0..7) {
                0 if !bytes.is_empty() => bytes[at] = self.rng.random(),
                1 if !bytes.is_empty() => bytes[at] = [0, 1, 0x7F, 0x80, 0xFF][self.rng.random_range(0..5)],
                2 => {
                    let n = self.rng.random_range(1..=16);
                    let mut extra = vec![0; n];
                    self.rng.fill_bytes(&mut extra);
                    bytes.splice(at..at, extra);
                }
                3 => {
                    let n = self.rng.random_range(1..=64).min(bytes.len() - at.min(bytes.len()));
                    bytes.drain(at..at + n);
                }
                4 if bytes.len() > at + 8 => {
                    let chunk = bytes[at..at + 8].to_vec();
                    let to = self.index(bytes.len());
                    bytes.splice(to..to, chunk);
                }
                5 if bytes.len() >= at + 8 => {
                    let v = huge_values(bytes.len())[self.rng.random_range(0..HUGE)];
                    bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
                }
                _ => {
                    // Splice in the tail of another message.
                    let from = self.index(other.len());
                    bytes.truncate(at);
                    bytes.extend_from_slice(&other[from..]);
                }
            }
        }
    }
}

const HUGE: usize = 9;

/// Length claims a hostile or broken sender might make.
fn huge_values(len: usize) -> [u64; HUGE] {
    let len = len as u64;
    [u64::MAX, 1 << 40, 1 << 32, u32::MAX as u64, 1 << 28, (1 << 28) - 1, len, len + 1, len / 2]
}

/// Byte offsets of every u64 length prefix of an encoded experience batch (fields in order).
fn experience_prefixes(b: &proto::ExperienceBatch) -> Vec<usize> {
    let mut at = vec![2];
    let mut pos = 2 + 8 + b.run_id.len() + 4 + 8 + 24 + 2 + 2 + 1 + 1;
    // (elements, bytes each, header bytes before the prefix)
    let vectors = [
        (b.obs.episode.len(), 8, 0),
        (b.obs.ego_image.len(), 1, 0),
        (b.obs.direction.len(), 1, 0),
        (b.obs.reward.len(), 4, 0),
        (b.obs.flags.len(), 1, 0),
        (b.obs.end.len(), 1, 0),
        (b.obs.leader.vx.len(), 2, 0),
        (b.obs.leader.vy.len(), 2, 0),
        (b.obs.leader.heading.len(), 1, 0),
        (b.obs.leader.age.len(), 2, 0),
        (b.obs.plan.len(), 1, 0),
        (b.obs.leader_image.len(), 1, 0),
        (b.obs.leader_pose.len(), 4, 0),
        (b.obs.belief.len(), 4, 2), // after the u16 belief_dim
        (b.action.len(), 1, 0),
    ];
    for (n, size, header) in vectors {
        pos += header;
        at.push(pos);
        pos += 8 + n * size;
    }
    at
}

/// Byte offsets of every u64 length prefix of an encoded weights message.
fn weights_prefixes(w: &WeightsMessage) -> Vec<usize> {
    let run = 2;
    let arch = run + 8 + w.run_id.len() + 4 + 8 + 8; // the model is a u32 variant tag
    let tensors = arch + 8 + w.arch_hash.len();
    vec![run, arch, tensors]
}

/// Byte offsets of every u64 length prefix of an encoded report.
fn report_prefixes(r: &ActorReport) -> Vec<usize> {
    match r {
        ActorReport::Hello { run_id, .. } => vec![6, 6 + 8 + run_id.len() + 4 + 4 + 2],
        ActorReport::Stats { run_id, .. } => vec![6, 6 + 8 + run_id.len() + 4 + 8 + 8 + 8 + 24 + 4],
    }
}

struct Corpus {
    messages: Vec<Vec<u8>>,
    /// (message index, offset of a length prefix).
    prefixes: Vec<(usize, usize)>,
}

fn corpus() -> Corpus {
    let small = BatchShape { num_envs: 2, steps: 3, view_size: 3, horizon: 2, belief_dim: 0 };
    let batches = [sample::experience(sample::TINY, 1), sample::experience(small, 2)];
    let weights = sample::weights(ModelId::WorldModel, 64, 3);
    let reports = [sample::hello(4), sample::stats(3, 5)];
    let mut messages = Vec::new();
    let mut prefixes = Vec::new();
    for b in &batches {
        prefixes.extend(experience_prefixes(b).into_iter().map(|p| (messages.len(), p)));
        messages.push(encode(b));
    }
    prefixes.extend(weights_prefixes(&weights).into_iter().map(|p| (messages.len(), p)));
    messages.push(encode(&weights));
    for r in &reports {
        prefixes.extend(report_prefixes(r).into_iter().map(|p| (messages.len(), p)));
        messages.push(encode(r));
    }
    prefixes.push((messages.len(), 2));
    messages.push(encode(&sample::control(ControlCommand::Resume)));
    prefixes.push((messages.len(), 2));
    messages.push(encode(&sample::ack(6)));
    Corpus { messages, prefixes }
}

#[test]
fn the_counter_sees_allocations() {
    let (v, peak) = largest_allocation(|| vec![1u8; 1 << 20]);
    assert_eq!(v.len(), 1 << 20);
    assert!(peak >= 1 << 20);
    let ((), peak) = largest_allocation(|| ());
    assert_eq!(peak, 0);
}

#[test]
fn prefix_offsets_point_at_the_lengths() {
    let b = sample::experience(sample::REALISTIC, 9);
    let bytes = encode(&b);
    let lens = [
        b.run_id.len(),
        b.obs.episode.len(),
        b.obs.ego_image.len(),
        b.obs.direction.len(),
        b.obs.reward.len(),
    ];
    for (at, want) in experience_prefixes(&b).into_iter().zip(lens) {
        assert_eq!(u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()), want as u64);
    }
    let last = *experience_prefixes(&b).last().unwrap();
    assert_eq!(last + 8 + b.action.len(), bytes.len());
    let w = sample::weights(ModelId::Dqn, 10, 0);
    let bytes = encode(&w);
    let at = weights_prefixes(&w)[2];
    assert_eq!(u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()), w.safetensors.len() as u64);
    let r = sample::stats(7, 1);
    let bytes = encode(&r);
    let at = report_prefixes(&r)[1];
    assert_eq!(u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()), 7);
}

#[test]
fn truncations_at_every_length() {
    let mut f = Fuzz::new(1);
    let mut all = corpus().messages;
    all.push(encode(&sample::experience(sample::REALISTIC, 10)));
    for m in &all {
        let kind = f.case(m).expect("every corpus message decodes");
        for cut in 0..m.len() {
            // A prefix may happen to be a whole message of another type (a weights message cut
            // after its model tag reads as a control message; keys keep the types apart), never
            // of its own.
            assert_ne!(
                f.case(&m[..cut]),
                Some(kind),
                "a {cut}-byte prefix decodes as the whole message's type"
            );
        }
    }
    println!("truncations: {} cases", f.cases);
    assert!(f.cases > 50_000);
}

#[test]
fn bit_flips() {
    let mut f = Fuzz::new(2);
    let c = corpus();
    // Every single-bit flip of every small message.
    for m in &c.messages {
        for bit in 0..m.len() * 8 {
            let mut x = m.clone();
            x[bit / 8] ^= 1 << (bit % 8);
            f.case(&x);
        }
    }
    // Random multi-bit flips, the realistic batch included.
    let mut all = c.messages.clone();
    all.push(encode(&sample::experience(sample::REALISTIC, 11)));
    for i in 0..20_000 {
        let mut x = all[i % all.len()].clone();
        for _ in 0..f.rng.random_range(2..=16) {
            let bit = f.rng.random_range(0..x.len() * 8);
            x[bit / 8] ^= 1 << (bit % 8);
        }
        f.case(&x);
    }
    println!("bit flips: {} cases, {} still accepted", f.cases, f.accepted);
    assert!(f.cases > 30_000);
}

#[test]
fn huge_length_prefixes_and_plausible_garbage() {
    let mut f = Fuzz::new(3);
    let c = corpus();
    // Every length field of every message, claiming each huge value.
    for &(m, at) in &c.prefixes {
        for v in huge_values(c.messages[m].len()) {
            let mut x = c.messages[m].clone();
            x[at..at + 8].copy_from_slice(&v.to_le_bytes());
            f.case(&x);
        }
    }
    // Random bytes behind a valid schema (or report tag + schema), some with a huge length next.
    for i in 0..20_000 {
        let mut x = match i % 3 {
            0 => 1u16.to_le_bytes().to_vec(),
            1 => [(i % 2) as u8, 0, 0, 0, 1, 0].to_vec(),
            _ => {
                let mut x = 1u16.to_le_bytes().to_vec();
                x.extend(huge_values(0)[f.rng.random_range(0..HUGE)].to_le_bytes());
                x
            }
        };
        let n = f.rng.random_range(0..300);
        let start = x.len();
        x.resize(start + n, 0);
        f.rng.fill_bytes(&mut x[start..]);
        f.case(&x);
    }
    println!("huge lengths and garbage: {} cases", f.cases);
    assert!(f.cases > 20_000);
}

#[test]
fn random_edits_of_valid_messages() {
    let mut f = Fuzz::new(4);
    let c = corpus();
    for i in 0..50_000 {
        let mut x = c.messages[i % c.messages.len()].clone();
        let other = &c.messages[(i / c.messages.len()) % c.messages.len()];
        f.mutate(&mut x, other);
        f.case(&x);
    }
    println!("random edits: {} cases, {} still accepted", f.cases, f.accepted);
    assert!(f.cases >= 50_000);
}

/// A vector claiming 2^40 elements in every length field of a realistic message fails at once,
/// without allocating anything near its claim (and without a loop over the claimed length: the
/// test would never finish).
#[test]
fn a_declared_trillion_element_vector_fails_fast() {
    let l = Limits::default();
    let b = sample::experience(sample::REALISTIC, 12);
    let bytes = encode(&b);
    let start = Instant::now();
    for at in experience_prefixes(&b) {
        let mut x = bytes.clone();
        x[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (r, peak) = largest_allocation(|| decode_experience(&x, &l));
        assert!(matches!(r, Err(Reject::Malformed(_))), "prefix at {at}: {r:?}");
        assert!(peak <= 64 << 10, "prefix at {at}: a {peak}-byte allocation");
    }
    let w = sample::weights(ModelId::Bridge, 1 << 20, 13);
    let bytes = encode(&w);
    for at in weights_prefixes(&w) {
        let mut x = bytes.clone();
        x[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (r, peak) = largest_allocation(|| decode_weights(&x, &l));
        assert!(matches!(r, Err(Reject::Malformed(_))), "prefix at {at}: {r:?}");
        assert!(peak <= 64 << 10, "prefix at {at}: a {peak}-byte allocation");
    }
    let r = sample::stats(100, 14);
    let bytes = encode(&r);
    for at in report_prefixes(&r) {
        let mut x = bytes.clone();
        x[at..at + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (r, peak) = largest_allocation(|| decode_report(&x, &l));
        assert!(matches!(r, Err(Reject::Malformed(_))), "prefix at {at}: {r:?}");
        assert!(peak <= 64 << 10, "prefix at {at}: a {peak}-byte allocation");
    }
    println!("2^40-element claims rejected in {:?} in all", start.elapsed());
}

/// Every input of the coverage-guided campaigns' kept corpus (`fuzz/corpus/<target>/`, made by
/// `scripts/fuzz`) through all five decoders, under the same checks: the regression suite of what
/// libFuzzer found interesting. Fails if the corpus is missing, so it cannot pass by reading nothing.
#[test]
fn the_kept_fuzz_corpus_replays() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
    let mut f = Fuzz::new(15);
    for target in ["experience", "weights", "report", "control", "ack"] {
        let dir = root.join(target);
        let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        let (mut n, mut accepted) = (0, 0);
        for entry in entries {
            let input = std::fs::read(entry.unwrap().path()).unwrap();
            accepted += f.case(&input).is_some() as usize;
            n += 1;
        }
        assert!(n >= 4, "{}: {n} inputs; run scripts/fuzz to make the corpus", dir.display());
        assert!(accepted >= 1, "{}: no input of {n} decodes: the corpus lost its valid seeds", dir.display());
        println!("{target}: {n} corpus inputs replayed, {accepted} decode");
    }
}
