//! Bounded replay of experience tuples (s, a, r, s', terminated) and the Reverb-style rate limiter.
//!
//! Tuples are cut out of experience batches: within one stream, consecutive observations t and t+1
//! form a tuple unless t+1 starts a new episode (next-step auto-reset: that pair is no real
//! tuple). The replay keeps **each observation once**: a ring of rows of the observation record,
//! into which a batch's E·(T+1) rows go with one copy per column (from a received batch where it
//! lies, [`proto::ExperienceView`], with the record's one row routine), and a ring of tuples, each
//! the position of its s row (s' is the row after it) and its action ([`obs::Pairs`] when
//! sampled). The row ring has room for twice the tuples; a batch brings T+1 rows per stream for
//! T minus its episode starts tuples, so the rows of the `cap` newest tuples stay in the ring, and
//! the replay holds exactly `cap` tuples once full (the oldest go first, as in a ring of whole
//! tuples, with half the copying), unless episodes last under about two steps on average: then
//! the tuples whose rows are overwritten go too, and it holds fewer. The ring's memory is written
//! once when the replay is made, so a learner's footprint is fixed from its start.

use obs::{Observations, Pairs, Tuples, flags};
use proto::ExperienceView;
use rand::Rng;

/// A sampled minibatch.
pub type Sample = Tuples;

/// The rows and the tuples.
pub struct Replay {
    /// Tuple capacity.
    cap: usize,
    /// The row ring (`2 · cap` rows); row `p` (counted since the start) sits at `p % rows.len()`.
    rows: Observations,
    /// Rows written since the start.
    written: u64,
    /// The tuple ring: each tuple's s row (counted since the start; s' is the row after it).
    first: Vec<u64>,
    /// The tuple ring: each tuple's action.
    action: Vec<u8>,
    /// Next slot of the tuple ring.
    head: usize,
    /// Tuples held.
    len: usize,
    /// Tuples inserted since the start (the rate limiter's clock).
    pub inserted: u64,
}

impl Replay {
    /// Room for `cap` tuples of views `view_size`² and plans of `horizon` actions, with beliefs of
    /// width `belief_dim` per observation (0: none).
    pub fn new(cap: usize, view_size: usize, horizon: usize, belief_dim: usize) -> Replay {
        assert!(cap > 0, "a replay holds at least one tuple");
        let mut rows = Observations::zeroed_with_beliefs(2 * cap, view_size, horizon, belief_dim);
        // Claim the ring's memory now: its zeroed pages are only reserved until written, and would
        // otherwise be taken one by one over the run's first minutes (an out-of-memory then, not
        // at start; and a learner whose footprint grows long after it started).
        let blank = rows.zeroed_like(1024.min(2 * cap));
        for at in (0..2 * cap).step_by(blank.len()) {
            rows.copy_rows(at, &blank, 0, blank.len().min(2 * cap - at));
        }
        Replay {
            cap,
            rows,
            written: 0,
            first: vec![0; cap],
            action: vec![0; cap],
            head: 0,
            len: 0,
            inserted: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    /// Tuples it holds when full.
    pub fn capacity(&self) -> usize {
        self.cap
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Inserts every real tuple of a validated batch; returns how many.
    pub fn insert_batch(&mut self, b: &ExperienceView<'_>) -> usize {
        assert_eq!(
            (b.obs.view_size, b.obs.horizon, b.obs.belief_dim),
            (self.rows.view_size, self.rows.horizon, self.rows.belief_dim),
            "validated against the run config"
        );
        // the batch's rows in one copy per column (split where the ring wraps); only the newest
        // ring-full if the batch is larger than the ring
        let (rows, ring) = (b.obs_len(), self.rows.len());
        let skip = rows.saturating_sub(ring);
        let from = self.written;
        self.written += skip as u64;
        self.write_rows(b, skip, rows - skip);
        // the tuples whose rows were just overwritten go (none unless episodes average under
        // about two steps: see the module doc)
        let alive = self.written.saturating_sub(ring as u64);
        while self.len > 0 && self.first[self.oldest()] < alive {
            self.len -= 1;
        }
        let t = b.steps as usize;
        let mut n = 0;
        for e in 0..b.num_envs as usize {
            for k in 0..t {
                let i = b.obs_index(e, k);
                // t → t+1 is a real tuple unless t+1 starts an episode (counted even where the
                // ring could not keep it: inserted and at once overwritten)
                if !b.obs.flag(i + 1, flags::IS_FIRST) {
                    if i >= skip {
                        self.push(from + i as u64, b.action[e * t + k]);
                    }
                    n += 1;
                }
            }
        }
        self.inserted += n as u64;
        n
    }

    /// Slot of the oldest tuple held.
    fn oldest(&self) -> usize {
        (self.head + self.cap - self.len) % self.cap
    }

    /// Appends rows `i..i + m` of `b` to the row ring, split where it wraps.
    fn write_rows(&mut self, b: &ExperienceView<'_>, i: usize, m: usize) {
        let ring = self.rows.len();
        let mut done = 0;
        while done < m {
            let at = ((self.written + done as u64) % ring as u64) as usize;
            let k = (m - done).min(ring - at);
            self.rows.copy_rows_from(at, &b.obs, i + done, k);
            done += k;
        }
        self.written += m as u64;
    }

    /// Adds the tuple from row `s` (counted since the start) by `action`, over the oldest when full.
    fn push(&mut self, s: u64, action: u8) {
        self.first[self.head] = s;
        self.action[self.head] = action;
        self.head = (self.head + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }

    /// The tuples at positions `idx` (0..[`Replay::len`], oldest first) as rows of [`Replay::rows`].
    pub fn pairs(&self, idx: &[usize]) -> Pairs {
        let ring = self.rows.len() as u64;
        let oldest = self.oldest();
        let mut p = Pairs {
            s: Vec::with_capacity(idx.len()),
            next: Vec::with_capacity(idx.len()),
            action: Vec::with_capacity(idx.len()),
        };
        for &i in idx {
            assert!(i < self.len, "tuple {i} of {}", self.len);
            let slot = (oldest + i) % self.cap;
            let s = self.first[slot];
            p.s.push((s % ring) as usize);
            p.next.push(((s + 1) % ring) as usize);
            p.action.push(self.action[slot]);
        }
        p
    }

    /// `n` tuples drawn uniformly with replacement, as rows of [`Replay::rows`] (for a consumer
    /// that reads only some columns where they lie).
    pub fn sample_pairs<R: Rng>(&self, n: usize, rng: &mut R) -> Pairs {
        assert!(self.len > 0, "sampling an empty replay");
        let idx: Vec<usize> = (0..n).map(|_| rng.random_range(0..self.len)).collect();
        self.pairs(&idx)
    }

    /// `n` tuples drawn uniformly with replacement, their rows gathered.
    pub fn sample<R: Rng>(&self, n: usize, rng: &mut R) -> Sample {
        self.sample_pairs(n, rng).gather(&self.rows)
    }

    /// The row ring that [`Replay::pairs`] index.
    pub fn rows(&self) -> &Observations {
        &self.rows
    }

    /// Rows written since the start (the replay log's clock, `crate::replay_log`).
    pub fn written(&self) -> u64 {
        self.written
    }

    /// The oldest row the ring still holds, counted since the start: every row before it is
    /// overwritten, so no tuple refers to it.
    pub fn live_rows_from(&self) -> u64 {
        self.written.saturating_sub(self.rows.len() as u64)
    }
}

/// Reverb's `SampleToInsertRatio` limiter, both ways: sampling waits until the replay holds
/// `min_size` tuples, and while the samples drawn run more than `tolerance` ahead of
/// `spi · inserted`; inserting waits (once `min_size` is reached) while `spi · inserted` runs more
/// than `tolerance` ahead of the samples drawn. The actors are remote, so the learner enforces
/// the second half by holding them ([`proto::ControlCommand::Hold`]) while
/// [`RateLimiter::may_insert`] says no; serial mode simply does not step them.
#[derive(Clone, Copy, Debug)]
pub struct RateLimiter {
    pub samples_per_insert: f64,
    pub tolerance: f64,
    pub min_size: usize,
    /// Samples drawn so far.
    pub drawn: u64,
}

impl RateLimiter {
    /// Whether `n` more samples may be drawn now.
    pub fn may_sample(&self, replay: &Replay, n: usize) -> bool {
        replay.len() >= self.min_size.max(1)
            && (self.drawn + n as u64) as f64
                <= self.samples_per_insert * replay.inserted as f64 + self.tolerance
    }
    /// Whether more tuples may be inserted now.
    pub fn may_insert(&self, replay: &Replay) -> bool {
        replay.len() < self.min_size.max(1)
            || self.samples_per_insert * replay.inserted as f64 <= self.drawn as f64 + self.tolerance
    }

    pub fn record(&mut self, n: usize) {
        self.drawn += n as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::ExperienceBatch;
    use rand::SeedableRng;

    fn batch(e: usize, t: usize, first_at: Option<(usize, usize)>) -> ExperienceBatch {
        let shape = proto::BatchShape {
            num_envs: e as u16,
            steps: t as u16,
            view_size: 3,
            horizon: 2,
            belief_dim: 0,
        };
        let mut b = ExperienceBatch::zeroed("r", 0, shape);
        b.obs.ego_image.fill(1);
        b.obs.leader_image.fill(2);
        b.obs.leader_pose.fill(1);
        for (i, r) in b.obs.reward.iter_mut().enumerate() {
            *r = i as f32;
        }
        for (i, a) in b.action.iter_mut().enumerate() {
            *a = (i % 4) as u8;
        }
        if let Some((env, k)) = first_at {
            b.obs.flags[env * (t + 1) + k] = flags::IS_FIRST;
            b.obs.flags[env * (t + 1) + k - 1] = flags::TERMINATED;
            b.obs.end[env * (t + 1) + k - 1] = obs::End::Escorted.code();
        }
        b
    }

    /// Every tuple held, oldest first, its rows gathered.
    fn held(r: &Replay) -> Tuples {
        r.pairs(&(0..r.len()).collect::<Vec<_>>()).gather(r.rows())
    }

    #[test]
    fn tuples_skip_resets_and_take_the_arrival_reward() {
        let mut r = Replay::new(100, 3, 2, 0);
        assert_eq!(r.insert_batch(&batch(2, 4, None).view()), 8);
        // env 1, step 2 → 3 is a reset: 7 tuples
        assert_eq!(r.insert_batch(&batch(2, 4, Some((1, 3))).view()), 7);
        assert_eq!(r.len(), 15);
        let all = held(&r);
        assert_eq!(all.reward[0], 1.0); // arriving at obs 1 of env 0
        assert_eq!(all.action[1], 1);
        assert!(all.s.ego_image[..27].iter().all(|&x| x == 1));
        assert!(all.s.leader_image[..27].iter().all(|&x| x == 2));
        // each observation is stored once: 2 batches of 2 streams of 5 rows
        assert_eq!(r.written, 20);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let s = r.sample(64, &mut rng);
        assert_eq!(s.action.len(), 64);
        assert_eq!(s.s.ego_image.len(), 64 * 27);
        // the tuple into the terminal observation is marked terminated
        assert!(all.terminated.iter().filter(|&&t| t).count() == 1);
    }

    #[test]
    fn the_rows_hold_the_same_tuples_as_a_ring_of_whole_tuples() {
        // several resets, one-step episodes, and rings that wrap mid-run
        let mut b = batch(3, 6, Some((1, 3)));
        b.obs.flags[2 * 7 + 1] = flags::IS_FIRST;
        b.obs.flags[2 * 7] = flags::TRUNCATED;
        b.obs.flags[2 * 7 + 2] = flags::IS_FIRST; // a one-step episode: row 1 is in no tuple
        for (i, v) in b.obs.leader.vx.iter_mut().enumerate() {
            *v = i as i16;
        }
        for (i, v) in b.obs.episode.iter_mut().enumerate() {
            *v = i as u64;
        }
        for cap in [1, 2, 5, 11, 40] {
            let mut r = Replay::new(cap, 3, 2, 0);
            // what a ring of whole tuples would hold: every real tuple in order, the newest `cap`
            let mut want = Vec::new();
            for round in 0..3 {
                assert_eq!(r.insert_batch(&b.view()), 18 - 3, "round {round}");
                for e in 0..3 {
                    for k in 0..6 {
                        let (i, j) = (b.obs_index(e, k), b.obs_index(e, k + 1));
                        if !b.obs.flag(j, flags::IS_FIRST) {
                            let mut one = Tuples::zeroed(1, 3, 2);
                            one.set_run(0, &b.obs, i, &[b.action[e * 6 + k]]);
                            want.push(one);
                        }
                    }
                }
            }
            let newest = &want[want.len() - cap.min(want.len())..];
            let mut expect = Tuples::zeroed(newest.len(), 3, 2);
            for (slot, one) in newest.iter().enumerate() {
                expect.s.copy_row(slot, &one.s, 0);
                expect.next.copy_row(slot, &one.next, 0);
                expect.action[slot] = one.action[0];
                expect.reward[slot] = one.reward[0];
                expect.terminated[slot] = one.terminated[0];
            }
            assert_eq!(held(&r), expect, "cap {cap}");
            assert_eq!((r.len(), r.inserted), (cap.min(45), 45));
        }
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(10, 3, 2, 0);
        for _ in 0..5 {
            r.insert_batch(&batch(1, 4, None).view());
        }
        assert_eq!(r.len(), 10);
        assert_eq!(r.inserted, 20);
    }

    #[test]
    fn limiter_waits_for_inserts() {
        let mut r = Replay::new(100, 3, 2, 0);
        let mut l = RateLimiter { samples_per_insert: 2.0, tolerance: 0.0, min_size: 4, drawn: 0 };
        assert!(!l.may_sample(&r, 1));
        r.insert_batch(&batch(1, 4, None).view()); // 4 tuples → 8 samples allowed
        assert!(l.may_sample(&r, 8));
        l.record(8);
        assert!(!l.may_sample(&r, 1));
    }
}
