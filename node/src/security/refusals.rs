//! Counting what Zenoh refuses: it logs a failed login and an ACL denial only at debug/trace
//! level, so a `tracing` layer with its own filter counts them and logs each once per peer.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::sync::{Mutex, OnceLock};

/// Refusals counted by [`RefusalLayer`]: `kind` = `auth` (a failed login) or `acl` (a denied message).
pub fn refusals() -> &'static prometheus::IntCounterVec {
    static REFUSALS: OnceLock<prometheus::IntCounterVec> = OnceLock::new();
    REFUSALS.get_or_init(|| {
        let c = prometheus::IntCounterVec::new(
            prometheus::Opts::new(
                "mindbridge_zenoh_refusals_total",
                "Zenoh sessions refused at login (kind=auth) and messages denied by the access-control list (kind=acl)",
            ),
            &["kind"],
        )
        .expect("a valid metric");
        for kind in ["auth", "acl"] {
            c.with_label_values(&[kind]);
        }
        c
    })
}

/// The `tracing` targets [`RefusalLayer`] listens to, with their levels.
pub const REFUSAL_TARGETS: [(&str, tracing::Level); 2] = [
    ("zenoh::net::routing::interceptor::access_control", tracing::Level::TRACE),
    ("zenoh_transport::unicast::establishment::accept", tracing::Level::DEBUG),
];

/// Counts and logs (once per peer and refusal) what Zenoh refuses; install with
/// [`REFUSAL_TARGETS`] as its filter (node::logging does).
#[derive(Default)]
pub struct RefusalLayer {
    counter: RefusalCounter,
}

/// Counts the refusals in a stream of Zenoh log lines and logs each distinct one once: the
/// [`RefusalLayer`] of this process, and `zenohd-metrics` over the router's log
/// ([`super::ZenohdLog`]). The caller keeps, per thread of the logging process, whether the
/// access control is precomputing (see [`Line::Precomputing`]).
#[derive(Default)]
pub struct RefusalCounter {
    seen: Mutex<HashSet<String>>,
}

/// Limit on distinct refusals remembered for log-once (beyond it, refusals are counted, not logged).
const MAX_SEEN: usize = 4096;

#[derive(Default)]
struct Message(String);

impl tracing::field::Visit for Message {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        }
    }
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

/// What a Zenoh log line says about a refusal.
#[derive(Debug, PartialEq, Eq)]
pub enum Line {
    /// A refusal: its kind (`auth`, `acl`) and what was refused (the key of log-once).
    Refused(&'static str, String),
    /// The access control starts computing every permission of a key expression for a peer, to
    /// cache them: the decisions logged next on this thread are not messages being refused.
    Precomputing,
    /// Anything else.
    Other,
}

/// Classifies one Zenoh log line.
pub fn classify(target: &str, message: &str) -> Line {
    if target.starts_with(REFUSAL_TARGETS[0].0) {
        if message.contains("caching permissions for") {
            return Line::Precomputing;
        }
        // "<zid> on <subject> is unauthorized to <what> on <key>" (or "Using cached result: <zid> is …")
        let text = message.strip_prefix("Using cached result: ").unwrap_or(message);
        if let Some((who, what)) = text.split_once(" is unauthorized to ") {
            let zid = who.split(" on ").next().unwrap_or(who);
            return Line::Refused("acl", format!("peer {zid} may not {what}"));
        }
        if message.contains("did not match any configured ACL subject") {
            let zid = message.split_whitespace().next().unwrap_or("?");
            return Line::Refused("acl", format!("peer {zid} has no role in the access-control list"));
        }
    } else if target.starts_with(REFUSAL_TARGETS[1].0) && message.contains("UsrPwd") {
        // the handshake's error names the reason (invalid user, invalid password, no login), not the peer
        let reason = message.rsplit("UsrPwd extension - ").next().unwrap_or(message);
        let reason = reason.split(" at /").next().unwrap_or(reason);
        return Line::Refused("auth", format!("a session's login was refused: {reason}"));
    }
    Line::Other
}

/// A decision line (`… is authorized/unauthorized to …`, not a cached one) logged by the access
/// control's shared decision function, which serves both precomputing and real messages.
fn is_decision(message: &str) -> bool {
    !message.starts_with("Using cached result")
        && (message.contains(" is authorized to ")
            || message.contains(" is unauthorized to ")
            || message.contains(" has an authorization error "))
}

thread_local! {
    /// Set by a `caching permissions` line; cleared by the next line that is not a decision.
    static PRECOMPUTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

impl RefusalCounter {
    /// One log line of `target` with `message`, from a thread whose precomputing flag is
    /// `precomputing` (updated here: set by a `caching permissions` line, cleared by the next line
    /// that is not a decision).
    pub fn observe(&self, precomputing: &mut bool, target: &str, message: &str) {
        let line = classify(target, message);
        let was = *precomputing;
        *precomputing = line == Line::Precomputing || (was && is_decision(message));
        let Line::Refused(kind, what) = line else { return };
        if was && kind == "acl" && is_decision(message) {
            return;
        }
        refusals().with_label_values(&[kind]).inc();
        let first = {
            let mut seen = self.seen.lock().unwrap_or_else(|e| e.into_inner());
            seen.len() < MAX_SEEN && seen.insert(what.clone())
        };
        if first {
            tracing::warn!(target: "mindbridge::security", kind, "Zenoh refused: {what} (logged once)");
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RefusalLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: tracing_subscriber::layer::Context<'_, S>) {
        let mut msg = Message::default();
        event.record(&mut msg);
        PRECOMPUTING.with(|p| {
            let mut flag = p.get();
            self.counter.observe(&mut flag, event.metadata().target(), &msg.0);
            p.set(flag);
        });
    }
}
