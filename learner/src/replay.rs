//! Bounded replay of experience tuples (s, a, r, s', terminated) and the Reverb-style rate limiter.
//!
//! Tuples are cut out of experience batches: within one stream, consecutive observations t and t+1
//! form a tuple unless t+1 starts a new episode (next-step auto-reset: that pair is no real
//! tuple). The ring is an [`obs::Tuples`]: both sides are rows of the observation record, copied
//! in with its one row routine, so the replay holds whatever a batch carries. A ring overwrites
//! the oldest.

use obs::{Tuples, flags};
use proto::ExperienceBatch;
use rand::Rng;

/// A sampled minibatch.
pub type Sample = Tuples;

/// The ring of tuples.
pub struct Replay {
    cap: usize,
    len: usize,
    head: usize,
    ring: Tuples,
    /// Tuples inserted since the start (the rate limiter's clock).
    pub inserted: u64,
}

impl Replay {
    /// Room for `cap` tuples of views `view_size`² and plans of `horizon` actions, with beliefs of
    /// width `belief_dim` per observation (0: none).
    pub fn new(cap: usize, view_size: usize, horizon: usize, belief_dim: usize) -> Replay {
        let ring = Tuples::zeroed_with_beliefs(cap, view_size, horizon, belief_dim);
        Replay { cap, len: 0, head: 0, ring, inserted: 0 }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Inserts every real tuple of a validated batch; returns how many.
    pub fn insert_batch(&mut self, b: &ExperienceBatch) -> usize {
        assert_eq!(
            (b.obs.view_size, b.obs.horizon, b.obs.belief_dim),
            (self.ring.s.view_size, self.ring.s.horizon, self.ring.s.belief_dim),
            "validated against the run config"
        );
        let t = b.steps as usize;
        let mut n = 0;
        for e in 0..b.num_envs as usize {
            // runs of consecutive real tuples (cut where an observation starts an episode), each
            // copied column by column, split where the ring wraps
            let mut k = 0;
            while k < t {
                if b.obs.flag(b.obs_index(e, k + 1), flags::IS_FIRST) {
                    k += 1;
                    continue;
                }
                let mut end = k + 1;
                while end < t && !b.obs.flag(b.obs_index(e, end + 1), flags::IS_FIRST) {
                    end += 1;
                }
                let mut from = k;
                while from < end {
                    let m = (end - from).min(self.cap - self.head);
                    let actions = &b.action[e * t + from..e * t + from + m];
                    self.ring.set_run(self.head, &b.obs, b.obs_index(e, from), actions);
                    self.head = (self.head + m) % self.cap;
                    self.len = (self.len + m).min(self.cap);
                    from += m;
                }
                n += end - k;
                k = end;
            }
        }
        self.inserted += n as u64;
        n
    }

    /// `n` tuples drawn uniformly with replacement.
    pub fn sample<R: Rng>(&self, n: usize, rng: &mut R) -> Sample {
        self.ring.gather(&self.sample_indices(n, rng))
    }

    /// The indices into [`Replay::tuples`] of `n` tuples drawn uniformly with replacement (what
    /// [`Replay::sample`] gathers), for a consumer that reads only some columns.
    pub fn sample_indices<R: Rng>(&self, n: usize, rng: &mut R) -> Vec<usize> {
        assert!(self.len > 0, "sampling an empty replay");
        (0..n).map(|_| rng.random_range(0..self.len)).collect()
    }

    /// The ring; its first [`Replay::len`] tuples are filled.
    pub fn tuples(&self) -> &Tuples {
        &self.ring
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
            b.obs.end[env * (t + 1) + k - 1] = obs::end::ESCORTED;
        }
        b
    }

    #[test]
    fn tuples_skip_resets_and_take_the_arrival_reward() {
        let mut r = Replay::new(100, 3, 2, 0);
        assert_eq!(r.insert_batch(&batch(2, 4, None)), 8);
        // env 1, step 2 → 3 is a reset: 7 tuples
        assert_eq!(r.insert_batch(&batch(2, 4, Some((1, 3)))), 7);
        assert_eq!(r.len(), 15);
        assert_eq!(r.ring.reward[0], 1.0); // arriving at obs 1 of env 0
        assert_eq!(r.ring.action[1], 1);
        assert!(r.ring.s.ego_image[..27].iter().all(|&x| x == 1));
        assert!(r.ring.s.leader_image[..27].iter().all(|&x| x == 2));
        // the tuple into the terminal observation is marked terminated
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let s = r.sample(64, &mut rng);
        assert_eq!(s.action.len(), 64);
        assert_eq!(s.s.ego_image.len(), 64 * 27);
        assert!(r.ring.terminated.iter().filter(|&&t| t).count() == 1);
    }

    #[test]
    fn runs_insert_the_same_tuples_as_one_by_one() {
        // several resets and a ring that wraps mid-run
        let mut b = batch(3, 6, Some((1, 3)));
        b.obs.flags[2 * 7 + 1] = flags::IS_FIRST;
        b.obs.flags[2 * 7] = flags::TRUNCATED;
        for (i, v) in b.obs.leader.vx.iter_mut().enumerate() {
            *v = i as i16;
        }
        let mut r = Replay::new(11, 3, 2, 0);
        r.insert_batch(&b);
        let n = r.insert_batch(&b);
        assert_eq!(n, 18 - 2);
        let mut want = Tuples::zeroed(11, 3, 2);
        let mut slot = 0;
        for _ in 0..2 {
            for e in 0..3 {
                for k in 0..6 {
                    let (i, j) = (b.obs_index(e, k), b.obs_index(e, k + 1));
                    if !b.obs.flag(j, flags::IS_FIRST) {
                        want.set_run(slot % 11, &b.obs, i, &[b.action[e * 6 + k]]);
                        slot += 1;
                    }
                }
            }
        }
        assert_eq!(r.ring, want);
        assert_eq!((r.len(), r.head, r.inserted), (11, 32 % 11, 32));
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(10, 3, 2, 0);
        for _ in 0..5 {
            r.insert_batch(&batch(1, 4, None));
        }
        assert_eq!(r.len(), 10);
        assert_eq!(r.inserted, 20);
    }

    #[test]
    fn limiter_waits_for_inserts() {
        let mut r = Replay::new(100, 3, 2, 0);
        let mut l = RateLimiter { samples_per_insert: 2.0, tolerance: 0.0, min_size: 4, drawn: 0 };
        assert!(!l.may_sample(&r, 1));
        r.insert_batch(&batch(1, 4, None)); // 4 tuples → 8 samples allowed
        assert!(l.may_sample(&r, 8));
        l.record(8);
        assert!(!l.may_sample(&r, 1));
    }
}
