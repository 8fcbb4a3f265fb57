//! `RUN/status.jsonl`: what a run's processes did, one JSON object a line, for the tools that
//! supervise a run (`mbexperiment run`, `scripts/chaos`, `scripts/soak`, `scripts/scaling`).
//!
//! Log lines are for people and change with them; a tool that needs to know that a learner
//! resumed, how far it got or why it stopped reads this file instead. Every line is one
//! [`Record`]: `{"t":…,"pid":…,"event":"resumed","checkpoint":"…"}`. Lines are appended with one
//! `write` each (`O_APPEND`), so two processes may share the file; a
//! reader skips a line it cannot parse (a torn last line of a killed process).
//!
//! Writing is best effort: a status line that cannot be written is logged and the run goes on.

use std::io::Write as _;
use std::path::{Path, PathBuf};

/// The file's name in the run directory.
pub const FILE: &str = "status.jsonl";

/// What happened.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The learner serves its metrics (`http://METRICS/metrics`).
    Started { metrics: String },
    /// The learner continued from a checkpoint (its folder name, e.g. `v00000575-i0000057249`),
    /// with `replay` tuples in its replay after loading the replay log (0 without one).
    Resumed {
        checkpoint: String,
        env_steps: u64,
        #[serde(default)]
        replay: u64,
    },
    /// This learner process made its first DQN update, `seconds` after it started.
    FirstUpdate { seconds: f64, replay: u64 },
    /// The learner's counters, every `learner.progress_every_s`.
    Progress { env_steps: u64, dqn_updates: u64, episodes: usize, version: u64 },
    /// The learner started local actor `actor` as process `actor_pid`.
    ActorStarted { actor: u32, actor_pid: u32 },
    /// A process stopped cleanly: `signal`, `env-step budget`, `time budget`.
    Stopped { reason: String },
}

/// One line: when (Unix seconds), which process, what.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Record {
    pub t: f64,
    pub pid: u32,
    #[serde(flatten)]
    pub event: Event,
}

/// `run_dir/status.jsonl`.
pub fn path(run_dir: &Path) -> PathBuf {
    run_dir.join(FILE)
}

/// Appends `event` as this process's line to `run_dir/status.jsonl`; a failure is logged, not returned.
pub fn append(run_dir: &Path, event: Event) {
    let t =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    let record = Record { t, pid: std::process::id(), event };
    let path = path(run_dir);
    let result = serde_json::to_string(&record).map_err(std::io::Error::other).and_then(|mut line| {
        line.push('\n');
        std::fs::OpenOptions::new().create(true).append(true).open(&path)?.write_all(line.as_bytes())
    });
    if let Err(e) = result {
        tracing::warn!(file = %path.display(), "could not append a status line: {e}");
    }
}

/// Every line of `run_dir/status.jsonl` that parses, oldest first (none when there is no file).
pub fn read(run_dir: &Path) -> std::io::Result<Vec<Record>> {
    match std::fs::read_to_string(path(run_dir)) {
        Ok(text) => Ok(parse(&text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// The records in the last `max_bytes` of `run_dir/status.jsonl` (a cheap look at a long run's
/// latest lines; the first, cut line is skipped), oldest first.
pub fn tail(run_dir: &Path, max_bytes: u64) -> std::io::Result<Vec<Record>> {
    use std::io::{Read as _, Seek as _, SeekFrom};
    let mut f = match std::fs::File::open(path(run_dir)) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let len = f.metadata()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(max_bytes)))?;
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes)?;
    let text = String::from_utf8_lossy(&bytes);
    let whole = if len > max_bytes { text.split_once('\n').map_or("", |(_, rest)| rest) } else { &text };
    Ok(parse(whole))
}

/// The records of a status text, skipping lines that do not parse.
pub fn parse(text: &str) -> Vec<Record> {
    text.lines().filter_map(|line| serde_json::from_str(line).ok()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip_and_a_torn_line_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        append(dir.path(), Event::Started { metrics: "127.0.0.1:9000".into() });
        append(dir.path(), Event::Resumed { checkpoint: "v1-i2".into(), env_steps: 7, replay: 9 });
        append(dir.path(), Event::ActorStarted { actor: 1, actor_pid: 42 });
        let mut f = std::fs::OpenOptions::new().append(true).open(path(dir.path())).unwrap();
        f.write_all(b"{\"t\":1,\"pid\":3,\"event\":\"progr").unwrap();
        let records = read(dir.path()).unwrap();
        let events: Vec<_> = records.iter().map(|r| r.event.clone()).collect();
        assert_eq!(
            events,
            [
                Event::Started { metrics: "127.0.0.1:9000".into() },
                Event::Resumed { checkpoint: "v1-i2".into(), env_steps: 7, replay: 9 },
                Event::ActorStarted { actor: 1, actor_pid: 42 },
            ]
        );
        assert!(records.iter().all(|r| r.pid == std::process::id() && r.t > 0.0));
        let last = tail(dir.path(), 130).unwrap();
        assert_eq!(last.iter().map(|r| r.event.clone()).collect::<Vec<_>>(), [events[2].clone()]);
    }

    #[test]
    fn the_wire_form_is_flat() {
        let r = Record { t: 1.5, pid: 9, event: Event::Stopped { reason: "signal".into() } };
        assert_eq!(
            serde_json::to_string(&r).unwrap(),
            r#"{"t":1.5,"pid":9,"event":"stopped","reason":"signal"}"#
        );
        assert!(read(Path::new("/nonexistent-run-dir")).unwrap().is_empty());
    }
}
