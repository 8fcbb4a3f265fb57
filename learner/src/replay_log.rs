//! The replay log: the replay made durable, so that a learner killed with `kill -9` resumes on
//! the data it had (issue 22).
//!
//! Every accepted batch is appended, as it arrived on the wire, to `RUN/replay/`, **before** the
//! learner acknowledges it to its actor: the acknowledgement means "this batch survives my
//! crash". The replay's contents are a function of the batches inserted, in order
//! ([`crate::replay::Replay::insert_batch`]), so the log *is* the snapshot: a resumed learner
//! inserts the log's batches again and holds the same tuples. Batches before the checkpoint's
//! mark ([`crate::checkpoint::Counters::replay_log_next`]) only refill the ring (the checkpoint's
//! counters already count them); those after it are taken in as if they had just arrived (counted,
//! their sequences noted), since the learner that died had accepted and acknowledged them.
//!
//! Layout: segment files `seg-<first record index, 16 digits>.log`, each a run of records
//! `"MBR1" | payload length u32 | crc32c u32 | record index u64 | payload`, little-endian; the
//! CRC covers the index and the payload. A new segment starts at `learner.replay_log_segment_mib`
//! and at every process start (a torn tail of a killed writer is cut off at load and never
//! appended to). A segment is deleted once the ring holds none of its rows and the latest
//! checkpoint's mark is past it; so the log stays about the size of the ring (two rows per tuple
//! of `learner.replay_capacity`) plus one segment.
//!
//! Flush rule: one `write` per record, no buffering in the process, so a record the learner has
//! acknowledged is in the page cache, which outlives the process; the log is `fsync`ed before
//! every checkpoint, so a checkpoint's mark never points past what a machine crash would keep. A
//! machine crash may still lose the acknowledged records after the last checkpoint (documented in
//! docs/DECISIONS.md).

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};

use anyhow::Context;

/// The log's folder in the run directory.
pub const DIR: &str = "replay";
const MAGIC: &[u8; 4] = b"MBR1";
const HEADER: usize = 20;
/// A record longer than this is corruption, not a batch (the wire's own cap is far below).
const MAX_RECORD: u32 = 1 << 30;

/// One segment file.
#[derive(Debug)]
struct Segment {
    path: PathBuf,
    /// One past the index of its last record.
    end: u64,
    bytes: u64,
    /// The replay's rows written when its last record had been inserted.
    rows_end: u64,
}

/// What [`ReplayLog::open`] read.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Loaded {
    pub records: u64,
    pub bytes: u64,
    /// Records skipped: a bad frame or CRC (the rest of that segment is skipped too).
    pub corrupt: u64,
}

/// The open log.
pub struct ReplayLog {
    dir: PathBuf,
    segment_bytes: u64,
    segments: VecDeque<Segment>,
    /// The segment appended to (the last of `segments`), once a record was written this process.
    file: Option<File>,
    next: u64,
}

impl ReplayLog {
    /// Opens the log in `dir` (created if missing) and hands every intact record to `record`
    /// (its index and payload), oldest first; `record` returns the replay's rows written after
    /// taking it in. New records go to a new segment, numbered from after the last record read
    /// and from `first_new` at least (the checkpoint's mark: a log deleted or cut short must not
    /// number new records below it, where a resume would take them for counted ones).
    pub fn open(
        dir: &Path,
        segment_bytes: u64,
        first_new: u64,
        mut record: impl FnMut(u64, &[u8]) -> anyhow::Result<u64>,
    ) -> anyhow::Result<(ReplayLog, Loaded)> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut paths: Vec<(u64, PathBuf)> = Vec::new();
        for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
            let path = entry?.path();
            let first = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("seg-")?.strip_suffix(".log")?.parse::<u64>().ok());
            match first {
                Some(first) => paths.push((first, path)),
                None => tracing::warn!(file = %path.display(), "not a replay-log segment; ignored"),
            }
        }
        paths.sort();
        let (mut segments, mut loaded, mut next, mut rows_end) = (VecDeque::new(), Loaded::default(), 0, 0);
        for (first, path) in paths {
            let mut bytes = Vec::new();
            File::open(&path)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .with_context(|| format!("reading {}", path.display()))?;
            let mut at = 0;
            let mut end = first.max(next);
            while at < bytes.len() {
                let Some((index, payload)) = frame(&bytes[at..]) else {
                    tracing::warn!(
                        file = %path.display(),
                        offset = at,
                        skipped = bytes.len() - at,
                        "a torn or corrupt replay-log record: the rest of the segment is skipped"
                    );
                    loaded.corrupt += 1;
                    break;
                };
                if index < next {
                    tracing::warn!(file = %path.display(), index, "a replay-log record out of order; skipped");
                    loaded.corrupt += 1;
                } else {
                    rows_end = record(index, payload)?;
                    loaded.records += 1;
                    loaded.bytes += (HEADER + payload.len()) as u64;
                    (next, end) = (index + 1, index + 1);
                }
                at += HEADER + payload.len();
            }
            segments.push_back(Segment { path, end, bytes: at as u64, rows_end });
        }
        let next = next.max(first_new);
        Ok((ReplayLog { dir: dir.to_path_buf(), segment_bytes, segments, file: None, next }, loaded))
    }

    /// Index of the next record (the checkpoint's mark).
    pub fn next_index(&self) -> u64 {
        self.next
    }

    /// Bytes of the log on disk.
    pub fn bytes(&self) -> u64 {
        self.segments.iter().map(|s| s.bytes).sum()
    }

    /// Appends one record (`payload`: a batch as received); returns its index. Errors leave the
    /// log as it was for a reader (a partial record is cut at load), and the next append starts
    /// a new segment.
    pub fn append(&mut self, payload: &[u8]) -> anyhow::Result<u64> {
        let roll = self.segments.back().is_none_or(|s| s.bytes >= self.segment_bytes);
        if self.file.is_none() || roll {
            let path = self.dir.join(format!("seg-{:016}.log", self.next));
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .with_context(|| format!("creating {}", path.display()))?;
            let rows_end = self.segments.back().map_or(0, |s| s.rows_end);
            self.segments.push_back(Segment { path, end: self.next, bytes: 0, rows_end });
            self.file = Some(file);
        }
        let index = self.next;
        let len =
            u32::try_from(payload.len()).ok().filter(|&n| n <= MAX_RECORD).context("a record over 1 GiB")?;
        let mut crc = crc32c::crc32c(&index.to_le_bytes());
        crc = crc32c::crc32c_append(crc, payload);
        let mut head = [0u8; HEADER];
        head[..4].copy_from_slice(MAGIC);
        head[4..8].copy_from_slice(&len.to_le_bytes());
        head[8..12].copy_from_slice(&crc.to_le_bytes());
        head[12..].copy_from_slice(&index.to_le_bytes());
        let file = self.file.as_mut().expect("opened above");
        let segment = self.segments.back_mut().expect("opened above");
        let written = file.write_all(&head).and_then(|()| file.write_all(payload));
        if let Err(e) = written {
            // whatever part went out is a torn record to a reader: never append after it
            self.file = None;
            segment.bytes = self.segment_bytes; // the next append starts a new segment
            return Err(e).with_context(|| format!("appending to {}", segment.path.display()));
        }
        segment.bytes += (HEADER + payload.len()) as u64;
        segment.end = index + 1;
        self.next = index + 1;
        Ok(index)
    }

    /// Notes the replay's rows written after the last appended record was inserted.
    pub fn inserted(&mut self, rows_end: u64) {
        if let Some(s) = self.segments.back_mut() {
            s.rows_end = rows_end;
        }
    }

    /// Deletes the oldest segments the log no longer needs: every row they wrote is older than
    /// `live_rows_from` (the oldest row the ring still holds) and every record is before `mark`
    /// (the latest checkpoint's). The segment appended to stays. Returns the bytes freed.
    pub fn retire(&mut self, live_rows_from: u64, mark: u64) -> u64 {
        let mut freed = 0;
        while self.segments.len() > 1
            && let Some(s) = self.segments.front()
            && s.rows_end <= live_rows_from
            && s.end <= mark
        {
            let s = self.segments.pop_front().expect("non-empty");
            match std::fs::remove_file(&s.path) {
                Ok(()) => freed += s.bytes,
                Err(e) => tracing::warn!(file = %s.path.display(), "deleting a replay-log segment: {e}"),
            }
        }
        freed
    }

    /// Makes everything appended so far durable (before a checkpoint names it).
    pub fn sync(&self) -> anyhow::Result<()> {
        if let Some(f) = &self.file {
            f.sync_data().with_context(|| format!("syncing the replay log in {}", self.dir.display()))?;
        }
        fsio::sync_dir(&self.dir).with_context(|| format!("syncing {}", self.dir.display()))
    }

    /// The record at the start of `bytes`: its index and payload, if its frame and CRC are whole.
    #[cfg(test)]
    fn first_record(bytes: &[u8]) -> Option<(u64, &[u8])> {
        frame(bytes)
    }
}

/// Reads one record's frame at the start of `bytes`.
fn frame(bytes: &[u8]) -> Option<(u64, &[u8])> {
    let head = bytes.get(..HEADER)?;
    if &head[..4] != MAGIC {
        return None;
    }
    let len = u32::from_le_bytes(head[4..8].try_into().ok()?);
    let crc = u32::from_le_bytes(head[8..12].try_into().ok()?);
    let index = u64::from_le_bytes(head[12..20].try_into().ok()?);
    if len > MAX_RECORD {
        return None;
    }
    let payload = bytes.get(HEADER..HEADER + len as usize)?;
    let want = crc32c::crc32c_append(crc32c::crc32c(&index.to_le_bytes()), payload);
    (want == crc).then_some((index, payload))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mb-replay-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn read_all(dir: &Path, seg: u64) -> (ReplayLog, Vec<(u64, Vec<u8>)>, Loaded) {
        let mut got = Vec::new();
        let (log, loaded) = ReplayLog::open(dir, seg, 0, |i, p| {
            got.push((i, p.to_vec()));
            Ok(i * 10)
        })
        .unwrap();
        (log, got, loaded)
    }

    #[test]
    fn records_come_back_in_order_across_segments_and_restarts() {
        let dir = temp("order");
        let (mut log, got, _) = read_all(&dir, 100);
        assert!(got.is_empty());
        for k in 0..7u64 {
            assert_eq!(log.append(&[k as u8; 40]).unwrap(), k);
            log.inserted(k * 10);
        }
        // 60 bytes a record, a new segment from 100 bytes: two records a segment
        assert_eq!(log.segments.len(), 4);
        assert_eq!(log.bytes(), 7 * 60);
        drop(log);
        let (mut log, got, loaded) = read_all(&dir, 100);
        assert_eq!(loaded, Loaded { records: 7, bytes: 420, corrupt: 0 });
        assert_eq!(got.iter().map(|(i, _)| *i).collect::<Vec<_>>(), (0..7).collect::<Vec<_>>());
        assert!(got.iter().all(|(i, p)| p == &vec![*i as u8; 40]));
        // a restarted writer continues the indices in a new segment
        assert_eq!(log.append(b"eight").unwrap(), 7);
        assert_eq!(log.segments.len(), 5);
        // a log deleted behind a checkpoint's mark numbers its new records from the mark
        drop(log);
        std::fs::remove_dir_all(&dir).unwrap();
        let (mut log, _) = ReplayLog::open(&dir, 100, 42, |_, _| Ok(0)).unwrap();
        assert_eq!(log.append(b"new").unwrap(), 42);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_tail_or_a_flipped_bit_is_skipped_and_counted() {
        let dir = temp("torn");
        let (mut log, _, _) = read_all(&dir, 1 << 20);
        for k in 0..3u64 {
            log.append(&[k as u8; 16]).unwrap();
        }
        let path = log.segments.back().unwrap().path.clone();
        drop(log);
        // a kill in the middle of the fourth record's write
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&b"MBR1\x10\0\0\0"[..]).unwrap();
        drop(f);
        let (_, got, loaded) = read_all(&dir, 1 << 20);
        assert_eq!((got.len(), loaded.corrupt), (3, 1));
        // a flipped payload bit fails its CRC: it and the rest of its segment are skipped
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[HEADER + 36 + 3] ^= 1;
        assert!(ReplayLog::first_record(&bytes[HEADER + 16..]).is_none());
        std::fs::write(&path, &bytes).unwrap();
        let (_, got, loaded) = read_all(&dir, 1 << 20);
        assert_eq!((got.len(), loaded.corrupt), (1, 1));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn segments_go_once_the_ring_and_the_checkpoint_are_past_them() {
        let dir = temp("retire");
        let (mut log, _, _) = read_all(&dir, 100);
        for k in 0..6u64 {
            log.append(&[0; 40]).unwrap();
            log.inserted((k + 1) * 10); // each record writes 10 rows
        }
        assert_eq!(log.segments.len(), 3); // records 0–1, 2–3, 4–5
        assert_eq!(log.retire(40, 0), 0, "the checkpoint's mark holds them");
        assert_eq!(log.retire(19, 6), 0, "the ring holds rows of the first");
        assert_eq!(log.retire(40, 6), 240, "two segments' rows are overwritten");
        assert_eq!(log.segments.len(), 1);
        assert_eq!(log.retire(1000, 100), 0, "the segment appended to stays");
        let (_, got, _) = read_all(&dir, 100);
        assert_eq!(got.iter().map(|(i, _)| *i).collect::<Vec<_>>(), [4, 5]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
