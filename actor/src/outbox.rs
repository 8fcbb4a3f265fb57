//! The actor's outbox: every experience batch it sent that the learner has not yet acknowledged
//! as durable ([`proto::Ack`]), kept so that it can be sent again when a learner comes back.
//!
//! Delivery is at least once: the actor re-sends what the learner's acknowledgements leave out,
//! and the learner takes each (actor, sequence) once. The outbox is bounded in bytes
//! (`actor.outbox_mib`); full, it drops its oldest batch, counts it, and says so in its reports
//! (`Stats::resend_from` rises past it), so the learner counts it too (as dropped, not lost).
//!
//! With a sequence ledger the outbox also lives in a folder beside it, one file per batch
//! (`<seq, 20 digits>.batch`, the encoded message as sent), so that an actor killed with
//! `kill -9` and restarted sends again what its predecessor had not seen acknowledged. A file is
//! written under a temporary name and renamed into place (a kill leaves a whole batch or none;
//! no fsync, as the ledger: the page cache outlives the process), and removed once acknowledged.
//! A file that does not parse as this actor's batch is removed and counted at load, never sent.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

/// One batch held.
struct Held {
    bytes: Vec<u8>,
    /// When this process last sent it (None: loaded from the folder, never sent by this process).
    sent: Option<Instant>,
}

/// What [`Outbox::open`] found in the folder.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Loaded {
    /// Batches kept for sending again.
    pub batches: usize,
    /// Files removed: unreadable, not a batch of this actor, or a partial write.
    pub discarded: usize,
}

/// The outbox.
pub struct Outbox {
    dir: Option<PathBuf>,
    held: BTreeMap<u64, Held>,
    bytes: usize,
    max_bytes: usize,
    /// The sequence number of the next new batch: the floor when nothing is held.
    next: u64,
    /// Batches dropped unacknowledged because the bound was reached, by this process.
    pub dropped: u64,
    /// Writes or removals in the folder that failed (the batch stays held in memory).
    pub disk_errors: u64,
}

impl Outbox {
    /// An outbox of at most `max_bytes` (0: none: nothing is kept), in `dir` when given (created
    /// if missing, its batches of actor `actor` loaded); `next` is the sequence number of the
    /// actor's next new batch.
    pub fn open(
        dir: Option<&Path>,
        max_bytes: usize,
        actor: u32,
        next: u64,
    ) -> anyhow::Result<(Outbox, Loaded)> {
        let mut outbox = Outbox {
            dir: dir.map(Path::to_path_buf),
            held: BTreeMap::new(),
            bytes: 0,
            max_bytes,
            next,
            dropped: 0,
            disk_errors: 0,
        };
        let mut loaded = Loaded::default();
        let Some(dir) = dir else { return Ok((outbox, loaded)) };
        std::fs::create_dir_all(dir).with_context(|| format!("creating the outbox {}", dir.display()))?;
        let limits = proto::Limits::default();
        for entry in
            std::fs::read_dir(dir).with_context(|| format!("reading the outbox {}", dir.display()))?
        {
            let path = entry?.path();
            let seq = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix(".batch"))
                .and_then(|n| n.parse::<u64>().ok());
            let keep = seq.and_then(|seq| {
                let bytes = std::fs::read(&path).ok()?;
                let b = proto::parse_experience(&bytes, &limits).ok()?;
                // a batch of this actor under its own name, and not beyond what the ledger names
                (b.actor_id == actor && b.seq == seq && seq < next).then_some((seq, bytes))
            });
            match keep {
                Some((seq, bytes)) if max_bytes > 0 => {
                    outbox.bytes += bytes.len();
                    outbox.held.insert(seq, Held { bytes, sent: None });
                    loaded.batches += 1;
                }
                _ => {
                    tracing::warn!(file = %path.display(), "removing an outbox file that is no batch of this actor");
                    let _ = std::fs::remove_file(&path);
                    loaded.discarded += 1;
                }
            }
        }
        outbox.evict();
        Ok((outbox, loaded))
    }

    /// Batches held.
    pub fn len(&self) -> usize {
        self.held.len()
    }
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// The oldest sequence number this actor may still send a batch under (`Stats::resend_from`).
    pub fn floor(&self) -> u64 {
        self.held.keys().next().copied().unwrap_or(self.next)
    }

    fn file(dir: &Path, seq: u64) -> PathBuf {
        dir.join(format!("{seq:020}.batch"))
    }

    /// Keeps batch `seq` (encoded as `bytes`), sent at `now`, until it is acknowledged; returns
    /// how many older batches the bound made it drop.
    pub fn push(&mut self, seq: u64, bytes: &[u8], now: Instant) -> u64 {
        self.next = self.next.max(seq + 1);
        if self.max_bytes == 0 {
            return 0;
        }
        if let Some(dir) = &self.dir {
            let (tmp, path) = (dir.join(format!(".{seq:020}.tmp")), Outbox::file(dir, seq));
            if let Err(e) = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &path)) {
                if self.disk_errors == 0 {
                    tracing::warn!("writing {} (kept in memory only): {e}", path.display());
                }
                self.disk_errors += 1;
            }
        }
        self.bytes += bytes.len();
        self.held.insert(seq, Held { bytes: bytes.to_vec(), sent: Some(now) });
        let before = self.dropped;
        self.evict();
        self.dropped - before
    }

    /// Drops the oldest batches while over the bound (the newest always stays).
    fn evict(&mut self) {
        while self.bytes > self.max_bytes && self.held.len() > 1 {
            let (seq, held) = self.held.pop_first().expect("non-empty");
            self.bytes -= held.bytes.len();
            self.dropped += 1;
            self.remove_file(seq);
        }
    }

    fn remove_file(&mut self, seq: u64) {
        if let Some(dir) = &self.dir
            && let Err(e) = std::fs::remove_file(Outbox::file(dir, seq))
            && e.kind() != std::io::ErrorKind::NotFound
        {
            self.disk_errors += 1;
        }
    }

    /// Forgets every batch below `next` (the learner holds them); returns how many.
    pub fn acknowledge(&mut self, next: u64) -> usize {
        let keep = self.held.split_off(&next);
        let done = std::mem::replace(&mut self.held, keep);
        for (&seq, held) in &done {
            self.bytes -= held.bytes.len();
            self.remove_file(seq);
        }
        done.len()
    }

    /// The batches from `next` on that are due to be sent again at `now`: never sent by this
    /// process, or last sent `after` ago or longer. Each returned is marked sent at `now`.
    pub fn due(&mut self, next: u64, after: Duration, now: Instant) -> Vec<(u64, Vec<u8>)> {
        self.held
            .range_mut(next..)
            .filter(|(_, h)| h.sent.is_none_or(|t| now.duration_since(t) >= after))
            .map(|(&seq, h)| {
                h.sent = Some(now);
                (seq, h.bytes.clone())
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(actor: u32, seq: u64) -> Vec<u8> {
        let mut b = proto::ExperienceBatch::zeroed("r", actor, proto::sample::TINY);
        b.seq = seq;
        proto::encode(&b)
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mb-outbox-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn acknowledged_batches_go_and_the_rest_come_back_after_a_restart() {
        let dir = temp("restart");
        let size = batch(3, 0).len();
        let (mut o, loaded) = Outbox::open(Some(&dir), 100 * size, 3, 0).unwrap();
        assert_eq!(loaded, Loaded::default());
        let t0 = Instant::now();
        for seq in 0..6 {
            assert_eq!(o.push(seq, &batch(3, seq), t0), 0);
        }
        assert_eq!((o.len(), o.floor(), o.bytes()), (6, 0, 6 * size));
        assert_eq!(o.acknowledge(2), 2);
        assert_eq!(o.floor(), 2);
        // nothing is due before `after`; everything from `next` on after it
        assert!(o.due(2, Duration::from_secs(5), t0).is_empty());
        let later = t0 + Duration::from_secs(5);
        let due: Vec<u64> = o.due(3, Duration::from_secs(5), later).into_iter().map(|(s, _)| s).collect();
        assert_eq!(due, [3, 4, 5]);
        assert!(o.due(3, Duration::from_secs(5), later).is_empty(), "marked sent");
        // a partial write, a stranger's batch and garbage are discarded; the rest loads unsent
        std::fs::write(dir.join(".00000000000000000009.tmp"), b"part").unwrap();
        std::fs::write(Outbox::file(&dir, 7), batch(4, 7)).unwrap();
        std::fs::write(Outbox::file(&dir, 8), b"garbage").unwrap();
        drop(o);
        let (mut o, loaded) = Outbox::open(Some(&dir), 100 * size, 3, 6).unwrap();
        assert_eq!(loaded, Loaded { batches: 4, discarded: 3 });
        assert_eq!(o.floor(), 2);
        let due: Vec<u64> = o.due(0, Duration::from_secs(5), t0).into_iter().map(|(s, _)| s).collect();
        assert_eq!(due, [2, 3, 4, 5], "loaded batches are due at once");
        o.acknowledge(6);
        assert!(o.is_empty());
        assert_eq!(o.floor(), 6);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "acknowledged files are removed");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_full_outbox_drops_its_oldest_and_counts_them() {
        let dir = temp("full");
        let size = batch(0, 0).len();
        let (mut o, _) = Outbox::open(Some(&dir), 3 * size, 0, 0).unwrap();
        let now = Instant::now();
        let dropped: u64 = (0..5).map(|seq| o.push(seq, &batch(0, seq), now)).sum();
        assert_eq!((dropped, o.dropped, o.len(), o.floor()), (2, 2, 3, 2));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
        // without a bound nothing is kept, and the floor follows the sequence
        let (mut none, _) = Outbox::open(None, 0, 0, 0).unwrap();
        none.push(0, &batch(0, 0), now);
        assert_eq!((none.len(), none.floor()), (0, 1));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
