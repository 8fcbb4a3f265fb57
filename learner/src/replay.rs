//! Bounded replay of experience tuples (s, a, r, s', terminated) and the Reverb-style rate limiter.
//!
//! Tuples are cut out of experience batches: within one stream, consecutive observations t and t+1
//! form a tuple unless t+1 starts a new episode (next-step auto-reset: that pair is no real
//! tuple). Each side keeps what any of the three learners reads: the object ids of the ego and
//! leader views, the planned actions and the leader's relative pose. A ring overwrites the oldest.

use proto::{ExperienceBatch, flags};
use rand::Rng;

use actor::inference::ObsSlices;

/// One side (s or s') of many tuples, struct-of-arrays.
#[derive(Clone, Debug, Default)]
pub struct Side {
    pub ego: Vec<u8>,
    pub leader: Vec<u8>,
    pub plan: Vec<u8>,
    pub vx: Vec<i16>,
    pub vy: Vec<i16>,
    pub heading: Vec<u8>,
    pub visible: Vec<bool>,
    pub age: Vec<u16>,
}

impl Side {
    fn with_capacity(n: usize, cells: usize, h: usize) -> Side {
        Side {
            ego: vec![0; n * cells],
            leader: vec![0; n * cells],
            plan: vec![0; n * h],
            vx: vec![0; n],
            vy: vec![0; n],
            heading: vec![0; n],
            visible: vec![false; n],
            age: vec![0; n],
        }
    }

    /// `a` followed by `b` (one batched feature computation for s and s').
    pub fn concat(a: &Side, b: &Side) -> Side {
        let cat = |x: &[u8], y: &[u8]| [x, y].concat();
        Side {
            ego: cat(&a.ego, &b.ego),
            leader: cat(&a.leader, &b.leader),
            plan: cat(&a.plan, &b.plan),
            vx: [&a.vx[..], &b.vx[..]].concat(),
            vy: [&a.vy[..], &b.vy[..]].concat(),
            heading: cat(&a.heading, &b.heading),
            visible: [&a.visible[..], &b.visible[..]].concat(),
            age: [&a.age[..], &b.age[..]].concat(),
        }
    }

    /// The arrays as policy input for `batch` entries.
    pub fn slices(&self, batch: usize, view_size: usize, horizon: usize) -> ObsSlices<'_> {
        ObsSlices {
            batch,
            view_size,
            horizon,
            ego_ids: &self.ego,
            leader_ids: &self.leader,
            plan: &self.plan,
            vx: &self.vx,
            vy: &self.vy,
            heading: &self.heading,
            visible: &self.visible,
            age: &self.age,
        }
    }
}

/// A sampled minibatch.
#[derive(Clone, Debug, Default)]
pub struct Sample {
    pub s: Side,
    pub next: Side,
    pub action: Vec<u8>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
}

/// The ring of tuples.
pub struct Replay {
    cap: usize,
    len: usize,
    head: usize,
    cells: usize,
    horizon: usize,
    s: Side,
    next: Side,
    action: Vec<u8>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    /// Tuples inserted since the start (the rate limiter's clock).
    pub inserted: u64,
    /// Object ids of one batch's observations (reused).
    scratch: Vec<u8>,
}

impl Replay {
    /// Room for `cap` tuples of views `view_size`² and plans of `horizon` actions.
    pub fn new(cap: usize, view_size: usize, horizon: usize) -> Replay {
        let cells = view_size * view_size;
        Replay {
            cap,
            len: 0,
            head: 0,
            cells,
            horizon,
            s: Side::with_capacity(cap, cells, horizon),
            next: Side::with_capacity(cap, cells, horizon),
            action: vec![0; cap],
            reward: vec![0.0; cap],
            terminated: vec![false; cap],
            inserted: 0,
            scratch: Vec::new(),
        }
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
            b.view_size as usize * b.view_size as usize,
            self.cells,
            "validated against the run config"
        );
        let (tp1, t) = (b.steps as usize + 1, b.steps as usize);
        // object ids of every observation once (each is the s of one tuple and the s' of another)
        let mut ids = std::mem::take(&mut self.scratch);
        ids.clear();
        ids.extend(b.ego_image.chunks_exact(3).map(|c| c[0]));
        ids.extend(b.leader_image.chunks_exact(3).map(|c| c[0]));
        let leader_off = b.obs_len() * self.cells;
        let mut n = 0;
        for e in 0..b.num_envs as usize {
            for k in 0..t {
                let (i, j) = (e * tp1 + k, e * tp1 + k + 1);
                if b.flags[j] & flags::IS_FIRST != 0 {
                    continue;
                }
                let slot = self.head;
                put_side(&mut self.s, slot, b, i, &ids, leader_off, self.cells, self.horizon);
                put_side(&mut self.next, slot, b, j, &ids, leader_off, self.cells, self.horizon);
                self.action[slot] = b.action[e * t + k];
                self.reward[slot] = b.reward[j];
                self.terminated[slot] = b.flags[j] & flags::TERMINATED != 0;
                self.head = (self.head + 1) % self.cap;
                self.len = (self.len + 1).min(self.cap);
                n += 1;
            }
        }
        self.inserted += n as u64;
        self.scratch = ids;
        n
    }

    /// `n` tuples drawn uniformly with replacement.
    pub fn sample<R: Rng>(&self, n: usize, rng: &mut R) -> Sample {
        assert!(self.len > 0, "sampling an empty replay");
        let (c, h) = (self.cells, self.horizon);
        let mut out = Sample::default();
        for _ in 0..n {
            let i = rng.random_range(0..self.len);
            get_side(&self.s, i, &mut out.s, c, h);
            get_side(&self.next, i, &mut out.next, c, h);
            out.action.push(self.action[i]);
            out.reward.push(self.reward[i]);
            out.terminated.push(self.terminated[i]);
        }
        out
    }
}

#[allow(clippy::too_many_arguments)]
fn put_side(
    side: &mut Side,
    slot: usize,
    b: &ExperienceBatch,
    i: usize,
    ids: &[u8],
    leader_off: usize,
    cells: usize,
    h: usize,
) {
    side.ego[slot * cells..(slot + 1) * cells].copy_from_slice(&ids[i * cells..(i + 1) * cells]);
    side.leader[slot * cells..(slot + 1) * cells]
        .copy_from_slice(&ids[leader_off + i * cells..leader_off + (i + 1) * cells]);
    side.plan[slot * h..(slot + 1) * h].copy_from_slice(&b.plan[i * h..(i + 1) * h]);
    side.vx[slot] = b.leader_vx[i];
    side.vy[slot] = b.leader_vy[i];
    side.heading[slot] = b.leader_heading[i];
    side.visible[slot] = b.flags[i] & flags::VISIBLE != 0;
    side.age[slot] = b.leader_age[i];
}

fn get_side(side: &Side, i: usize, out: &mut Side, cells: usize, h: usize) {
    out.ego.extend_from_slice(&side.ego[i * cells..(i + 1) * cells]);
    out.leader.extend_from_slice(&side.leader[i * cells..(i + 1) * cells]);
    out.plan.extend_from_slice(&side.plan[i * h..(i + 1) * h]);
    out.vx.push(side.vx[i]);
    out.vy.push(side.vy[i]);
    out.heading.push(side.heading[i]);
    out.visible.push(side.visible[i]);
    out.age.push(side.age[i]);
}

/// Reverb's `SampleToInsertRatio` limiter: sampling waits until the replay holds `min_size` tuples,
/// and while the samples drawn run more than `tolerance` ahead of `spi · inserted`. (Inserts are
/// never refused: the actors are remote and the ring simply overwrites; when actors outpace the
/// learner the excess is visible as a ratio below `spi` in the metrics.)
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
    pub fn record(&mut self, n: usize) {
        self.drawn += n as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn batch(e: usize, t: usize, first_at: Option<(usize, usize)>) -> ExperienceBatch {
        let n = e * (t + 1);
        let vs = 3;
        let mut b = ExperienceBatch {
            schema: proto::SCHEMA_VERSION,
            run_id: "r".into(),
            actor_id: 0,
            seq: 0,
            behaviour: Default::default(),
            num_envs: e as u16,
            steps: t as u16,
            view_size: vs,
            horizon: 2,
            episode: vec![0; n],
            ego_image: vec![1; n * 27],
            direction: vec![0; n],
            reward: (0..n).map(|i| i as f32).collect(),
            flags: vec![0; n],
            leader_vx: vec![0; n],
            leader_vy: vec![0; n],
            leader_heading: vec![0; n],
            leader_age: vec![0; n],
            plan: vec![0; n * 2],
            leader_image: vec![2; n * 27],
            leader_pose: vec![1; n * 3],
            action: (0..e * t).map(|i| (i % 4) as u8).collect(),
        };
        if let Some((env, k)) = first_at {
            b.flags[env * (t + 1) + k] = flags::IS_FIRST;
            b.flags[env * (t + 1) + k - 1] = flags::TERMINATED;
        }
        b
    }

    #[test]
    fn tuples_skip_resets_and_take_the_arrival_reward() {
        let mut r = Replay::new(100, 3, 2);
        assert_eq!(r.insert_batch(&batch(2, 4, None)), 8);
        // env 1, step 2 → 3 is a reset: 7 tuples
        assert_eq!(r.insert_batch(&batch(2, 4, Some((1, 3)))), 7);
        assert_eq!(r.len(), 15);
        assert_eq!(r.reward[0], 1.0); // arriving at obs 1 of env 0
        assert_eq!(r.action[1], 1);
        assert!(r.s.ego[..9].iter().all(|&x| x == 1) && r.s.leader[..9].iter().all(|&x| x == 2));
        // the tuple into the terminal observation is marked terminated
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let s = r.sample(64, &mut rng);
        assert_eq!(s.action.len(), 64);
        assert_eq!(s.s.ego.len(), 64 * 9);
        assert!(r.terminated.iter().filter(|&&t| t).count() == 1);
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(10, 3, 2);
        for _ in 0..5 {
            r.insert_batch(&batch(1, 4, None));
        }
        assert_eq!(r.len(), 10);
        assert_eq!(r.inserted, 20);
    }

    #[test]
    fn limiter_waits_for_inserts() {
        let mut r = Replay::new(100, 3, 2);
        let mut l = RateLimiter { samples_per_insert: 2.0, tolerance: 0.0, min_size: 4, drawn: 0 };
        assert!(!l.may_sample(&r, 1));
        r.insert_batch(&batch(1, 4, None)); // 4 tuples → 8 samples allowed
        assert!(l.may_sample(&r, 8));
        l.record(8);
        assert!(!l.may_sample(&r, 1));
    }
}
