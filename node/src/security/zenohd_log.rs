//! The router's refusals. In a cluster `zenohd` checks the logins and enforces the access-control
//! list, and zenohd 1.10 (built with its default features, without `stats`) exports no count of
//! either; it only logs them, at the same levels and targets as Zenoh inside our processes. So
//! `zenohd-metrics` starts `zenohd` as its child with those two targets switched on
//! ([`child_filter`]), reads its log lines, and counts them with the same [`RefusalCounter`] as the
//! in-process [`super::RefusalLayer`]; only the line framing ([`LogLine::parse`]) is new.

use std::collections::HashMap;

use super::refusals::{REFUSAL_TARGETS, RefusalCounter};

/// zenohd's filter when `RUST_LOG` is unset (its `init_logging`).
pub const ZENOHD_DEFAULT_FILTER: &str = "z=info";

/// The `RUST_LOG` to give zenohd: the user's filter (or zenohd's default) with the refusal
/// targets at the levels that log refusals.
pub fn child_filter(user: Option<&str>) -> String {
    let mut filter = user.filter(|s| !s.trim().is_empty()).unwrap_or(ZENOHD_DEFAULT_FILTER).to_string();
    for (target, level) in REFUSAL_TARGETS {
        filter.push_str(&format!(",{target}={}", level.as_str().to_ascii_lowercase()));
    }
    filter
}

/// One line of zenohd's log that comes from a refusal target. zenohd formats with
/// tracing-subscriber's full format, thread names and ids on and colours off (`NO_COLOR`):
/// `TIMESTAMP LEVEL [THREAD_NAME ]ThreadId(N) [SPANS: ]TARGET: MESSAGE`.
#[derive(Debug, PartialEq, Eq)]
pub struct LogLine<'a> {
    pub level: tracing::Level,
    /// `ThreadId(N)`: the access control's precomputing flag is per thread.
    pub thread: &'a str,
    pub target: &'static str,
    pub message: &'a str,
}

impl<'a> LogLine<'a> {
    /// The line if it is one of [`REFUSAL_TARGETS`]'; None for every other line.
    pub fn parse(line: &'a str) -> Option<LogLine<'a>> {
        let start = line.find(" ThreadId(")? + 1;
        let end = start + line[start..].find(')')? + 1;
        let thread = &line[start..end];
        let level = line[..start].split_whitespace().find_map(|w| w.parse::<tracing::Level>().ok())?;
        let rest = &line[end..];
        REFUSAL_TARGETS.iter().find_map(|&(target, _)| {
            let at = rest.find(&format!(" {target}: "))?;
            Some(LogLine { level, thread, target, message: &rest[at + target.len() + 3..] })
        })
    }
}

/// Follows zenohd's log: counts its refusals and says which lines to pass on.
#[derive(Default)]
pub struct ZenohdLog {
    counter: RefusalCounter,
    /// Precomputing flags by thread; threads are a fixed pool, so this stays small.
    precomputing: HashMap<String, bool>,
}

impl ZenohdLog {
    /// Counts `line` if it is a refusal; returns whether to pass it on to our own output (every
    /// line but the refusal targets' TRACE and DEBUG lines, which are on only to be counted).
    pub fn line(&mut self, line: &str) -> bool {
        let Some(l) = LogLine::parse(line) else { return true };
        let flag = self.precomputing.entry(l.thread.to_string()).or_default();
        self.counter.observe(flag, l.target, l.message);
        l.level < tracing::Level::DEBUG
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::security::refusals;

    // lines as zenohd 1.10.2 writes them (tests/tests/cluster.rs checks the real thing)
    const DENIED: &str = "2026-12-20T03:42:21.123456Z TRACE rx-1 ThreadId(12) zenoh::net::routing::interceptor::access_control: 3f1c on actor-1 is unauthorized to Put on mindbridge/r/experience/2";
    const CACHED: &str = "2026-12-20T03:42:21.123456Z TRACE rx-1 ThreadId(12) zenoh::net::routing::interceptor::access_control: Using cached result: 3f1c is unauthorized to Put on mindbridge/r/experience/2";
    const LOGIN: &str = "2026-12-20T03:42:21.123456Z DEBUG acc-0 ThreadId(07) net{zid=1}: zenoh_transport::unicast::establishment::accept: Received error UsrPwd extension - Invalid user at /src/x.rs";

    #[test]
    fn parses_the_refusal_targets_lines_only() {
        let l = LogLine::parse(DENIED).unwrap();
        assert_eq!((l.level, l.thread), (tracing::Level::TRACE, "ThreadId(12)"));
        assert_eq!(l.target, REFUSAL_TARGETS[0].0);
        assert!(l.message.starts_with("3f1c on actor-1 is unauthorized"));
        let l = LogLine::parse(LOGIN).unwrap();
        assert_eq!((l.level, l.target), (tracing::Level::DEBUG, REFUSAL_TARGETS[1].0));
        assert!(l.message.starts_with("Received error UsrPwd"));
        for other in [
            "2026-12-20T03:42:21.123456Z  INFO main ThreadId(01) zenohd: zenohd v1.10.2",
            "thread 'main' panicked at src/main.rs:1:1",
            "",
        ] {
            assert_eq!(LogLine::parse(other), None, "{other:?}");
        }
    }

    #[test]
    fn counts_refusals_and_hides_the_lines_switched_on_for_counting() {
        let (acl, auth) = (refusals().with_label_values(&["acl"]), refusals().with_label_values(&["auth"]));
        let (acl0, auth0) = (acl.get(), auth.get());
        let mut log = ZenohdLog::default();
        assert!(!log.line(DENIED) && !log.line(CACHED) && !log.line(LOGIN));
        assert!(log.line("2026-12-20T03:42:21.123456Z  WARN main ThreadId(01) zenohd: something"));
        // what the access control computes for its cache at a session's start is not a refusal
        let caching = "2026-12-20T03:42:21.123456Z TRACE rx-2 ThreadId(13) zenoh::net::routing::interceptor::access_control: ACL (ingress): caching permissions for `mindbridge/r/experience/2` ...";
        log.line(caching);
        log.line(&DENIED.replace("ThreadId(12)", "ThreadId(13)"));
        // ... other threads and lines after it are
        log.line(DENIED);
        assert!(acl.get() - acl0 >= 3 && auth.get() > auth0);
    }

    #[test]
    fn the_child_filter_keeps_the_users_and_adds_the_refusal_targets() {
        assert_eq!(
            child_filter(None),
            "z=info,zenoh::net::routing::interceptor::access_control=trace,\
             zenoh_transport::unicast::establishment::accept=debug"
        );
        assert!(child_filter(Some("debug")).starts_with("debug,zenoh::net"));
    }
}
