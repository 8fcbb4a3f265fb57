//! What the learner holds of each actor's batch sequence: at-least-once delivery, taken once.
//!
//! Actors number their batches 0, 1, 2, … (kept across restarts by their ledgers) and keep every
//! batch until the learner acknowledges it ([`proto::Ack`]: "I hold everything below `next`"),
//! re-sending what is not acknowledged. So a batch may arrive twice, or after a later one; the
//! learner takes each (actor, sequence) once. A batch missing from the sequence is *missing*
//! (a re-send may still bring it) until one of:
//! * it arrives;
//! * the actor reports that it will never send it (`Stats::resend_from` passed it: its outbox
//!   was full and dropped it): counted **dropped**;
//! * the actor started its sequence again (it lost its ledger: `Hello::next_seq` is below what
//!   the learner holds), or more than [`MAX_AHEAD`] later batches arrived while it stayed
//!   missing: counted **lost**.
//!
//! The state is part of the checkpoint's counters and is rebuilt from the replay log on resume,
//! so it is exactly what the learner holds durably.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

/// Batches held beyond a gap before the gap is given up as lost (a bound on the state of an actor
/// that never fills a gap and never reports past it).
pub const MAX_AHEAD: usize = 65_536;

/// One actor's sequence as the learner holds it.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sequence {
    /// Every batch below it is held (or was given up).
    pub next: u64,
    /// Batches held from `next` on: they came after a gap that a re-send may still fill.
    #[serde(default, skip_serializing_if = "BTreeSet::is_empty")]
    pub ahead: BTreeSet<u64>,
}

/// What became of a batch offered to [`Sequence::arrive`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arrival {
    /// Not held before: take it. `lost` batches were given up to keep the state bounded.
    New { lost: u64 },
    /// Held already (a re-send): drop it.
    Duplicate,
}

/// Batches given up, by why.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GivenUp {
    pub dropped: u64,
    pub lost: u64,
}

impl Sequence {
    /// Whether batch `seq` is held.
    pub fn holds(&self, seq: u64) -> bool {
        seq < self.next || self.ahead.contains(&seq)
    }

    /// Takes note of batch `seq`.
    pub fn arrive(&mut self, seq: u64) -> Arrival {
        if self.holds(seq) {
            return Arrival::Duplicate;
        }
        self.ahead.insert(seq);
        let mut lost = 0;
        while self.ahead.len() > MAX_AHEAD {
            // the oldest gap goes: everything up to the first batch held beyond it
            let first = *self.ahead.first().expect("non-empty");
            lost += first - self.next;
            self.next = first;
            self.advance();
        }
        self.advance();
        Arrival::New { lost }
    }

    /// Moves `next` over the batches held right after it.
    fn advance(&mut self) {
        while self.ahead.first() == Some(&self.next) {
            self.ahead.pop_first();
            self.next += 1;
        }
    }

    /// Batches missing now: below the newest held, not held.
    pub fn missing(&self) -> u64 {
        self.ahead.last().map_or(0, |&last| last + 1 - self.next - self.ahead.len() as u64)
    }

    /// The actor will send nothing below `floor` again: the batches missing below it are dropped.
    pub fn give_up_below(&mut self, floor: u64) -> GivenUp {
        if floor <= self.next {
            return GivenUp::default();
        }
        let held = self.ahead.range(..floor).count() as u64;
        let dropped = floor - self.next - held;
        self.ahead = self.ahead.split_off(&floor);
        self.next = floor;
        self.advance();
        GivenUp { dropped, lost: 0 }
    }

    /// The actor's next new batch is `next_seq`: below what is held, it started its sequence
    /// again (it lost its ledger; returns what was given up), and what is missing will never
    /// come: lost.
    pub fn actor_started(&mut self, next_seq: u64) -> Option<GivenUp> {
        let top = self.ahead.last().map_or(self.next, |&l| l + 1);
        if next_seq >= top {
            return None;
        }
        let lost = self.missing();
        *self = Sequence { next: next_seq, ahead: BTreeSet::new() };
        Some(GivenUp { dropped: 0, lost })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arrive_all(s: &mut Sequence, seqs: &[u64]) -> Vec<Arrival> {
        seqs.iter().map(|&q| s.arrive(q)).collect()
    }

    #[test]
    fn each_batch_is_taken_once_in_any_order() {
        let mut s = Sequence::default();
        let new = Arrival::New { lost: 0 };
        assert_eq!(arrive_all(&mut s, &[0, 1, 4, 3]), [new; 4]);
        assert_eq!((s.next, s.missing()), (2, 1));
        assert_eq!(arrive_all(&mut s, &[1, 3, 4]), [Arrival::Duplicate; 3]);
        assert_eq!(s.arrive(2), new, "the re-send fills the gap");
        assert_eq!((s.next, s.missing(), s.ahead.len()), (5, 0, 0));
        assert_eq!(s.arrive(0), Arrival::Duplicate);
    }

    #[test]
    fn a_floor_past_a_gap_drops_it_and_a_restarted_sequence_loses_it() {
        let mut s = Sequence::default();
        arrive_all(&mut s, &[0, 3, 5, 6]);
        assert_eq!(s.missing(), 3); // 1, 2, 4
        assert_eq!(s.give_up_below(4), GivenUp { dropped: 2, lost: 0 });
        assert_eq!((s.next, s.missing()), (4, 1));
        assert_eq!(s.give_up_below(2), GivenUp::default(), "an old floor changes nothing");
        // a ledger-less restart: sequence from 0 again; batch 4 will never come
        assert_eq!(s.actor_started(7), None, "a continued sequence is no restart");
        assert_eq!(s.actor_started(0), Some(GivenUp { dropped: 0, lost: 1 }));
        assert_eq!(s, Sequence::default());
        assert_eq!(s.arrive(0), Arrival::New { lost: 0 });
    }

    #[test]
    fn the_state_stays_bounded_when_a_gap_is_never_filled() {
        let mut s = Sequence::default();
        let seqs: Vec<u64> = (1..=MAX_AHEAD as u64 + 1).collect();
        let lost: u64 = arrive_all(&mut s, &seqs)
            .into_iter()
            .map(|a| match a {
                Arrival::New { lost } => lost,
                Arrival::Duplicate => panic!("no duplicates here"),
            })
            .sum();
        assert_eq!((lost, s.next, s.ahead.len()), (1, MAX_AHEAD as u64 + 2, 0));
    }
}
