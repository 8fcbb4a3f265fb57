//! The actor's sequence ledger: the sequence number of the last experience batch it handed to
//! Zenoh, kept in a file so that it survives `kill -9`, and the next incarnation of the same
//! actor continues the sequence instead of starting again at 0.
//!
//! That is what makes lost experience countable exactly (issue 11): the learner counts a gap in an
//! actor's sequence as lost batches, and because a restarted actor goes on from the ledger, the
//! batches that were in flight when it (or the learner) died show up as a gap instead of vanishing
//! with the process. The entry is written *before* the put: a batch the ledger names but the
//! learner never received is a gap; the other order could deliver a batch no ledger counts.
//!
//! The file holds one fixed-width decimal line, rewritten in place with one `pwrite` of 21 bytes
//! (a process killed at any moment leaves the old or the new value, never a mix; no fsync: the
//! page cache outlives the process, a machine crash may lose the last entries, and then the
//! learner sees the sequence restart, which it logs and does not count as loss).

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Width of an entry: 20 digits (u64::MAX) and a newline.
const WIDTH: usize = 21;

/// An open ledger.
pub struct Ledger {
    file: File,
    path: PathBuf,
}

impl Ledger {
    /// Opens (or creates) the ledger at `path`; returns it with the sequence number the next batch
    /// must carry (0 for a new ledger).
    pub fn open(path: &Path) -> anyhow::Result<(Ledger, u64)> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .with_context(|| format!("opening the sequence ledger {}", path.display()))?;
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let next = match text.trim() {
            "" => 0,
            t => {
                t.parse::<u64>().with_context(|| {
                    format!("the sequence ledger {} holds {t:?}, not a sequence number", path.display())
                })? + 1
            }
        };
        Ok((Ledger { file, path: path.to_path_buf() }, next))
    }

    /// Records that the batch with sequence number `seq` is being sent.
    pub fn record(&self, seq: u64) -> anyhow::Result<()> {
        let line = format!("{seq:>20}\n");
        debug_assert_eq!(line.len(), WIDTH);
        self.file
            .write_all_at(line.as_bytes(), 0)
            .with_context(|| format!("writing the sequence ledger {}", self.path.display()))
    }

    /// The last sequence number recorded in the ledger at `path` (None: no ledger or empty).
    pub fn last(path: &Path) -> Option<u64> {
        std::fs::read_to_string(path).ok()?.trim().parse().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reopened_ledger_continues_the_sequence() {
        let dir = std::env::temp_dir().join(format!("mb-ledger-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("sub/actor-3.seq");
        let (l, next) = Ledger::open(&path).unwrap();
        assert_eq!(next, 0);
        assert_eq!(Ledger::last(&path), None);
        for seq in [0, 1, 9, 10, 123_456_789_012] {
            l.record(seq).unwrap();
            assert_eq!(Ledger::last(&path), Some(seq));
        }
        drop(l);
        let (_, next) = Ledger::open(&path).unwrap();
        assert_eq!(next, 123_456_789_013);
        std::fs::write(&path, "garbage\n").unwrap();
        let err = Ledger::open(&path).err().unwrap().to_string();
        assert!(err.contains("not a sequence number"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
