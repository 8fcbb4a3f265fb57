//! Who may talk on a run's keys (SPEC §6, Security): per-run Zenoh user/password logins, the
//! access-control list of the two roles, and the counting of what Zenoh refuses.
//!
//! * [`Credentials`]: one login for the learner and one per actor id, random, in a TOML file that only
//!   its owner may read (`RUN_DIR/credentials.toml`, mode 0600). The embedded learner makes it; the
//!   actors it starts read it; a cluster makes it once with `learner --make-credentials DIR`.
//! * [`acl`]: Zenoh's `access_control` section. Actor `i` may put `experience/i` and `stats/i`, hold
//!   the token `actors/i`, subscribe to and query `weights/**`, subscribe to `ctl/**`; only the
//!   learner may put `weights/**` and `ctl/**` and receive `experience/**`. Everything else is denied.
//! * [`Security`]: how one process opens its session (a listener that checks logins and enforces the
//!   list, a client that logs in, or the explicit `--insecure`).
//! * [`RefusalLayer`]: Zenoh logs a failed login and an ACL denial only at debug/trace level; this
//!   `tracing` layer counts them (`mindbridge_zenoh_refusals_total{kind}`) and logs each one once
//!   per peer at warn level, whatever `RUST_LOG` says. In a cluster the router enforces, and
//!   [`ZenohdLog`] counts the same lines in `zenohd`'s log (the `zenohd-metrics` binary).

mod acl;
mod cluster;
mod credentials;
mod refusals;
mod session;
#[cfg(test)]
mod tests;
mod zenohd_log;

pub use acl::acl;
pub use cluster::{SECRETS_DIR, make_cluster};
pub use credentials::{
    ACTORS_DIR, ActorLogin, CREDENTIALS_FILE, Credentials, DICTIONARY_FILE, LEARNER_FILE, LEARNER_USER,
    Login, actor_user, credentials_in,
};
pub use refusals::{Line, REFUSAL_TARGETS, RefusalCounter, RefusalLayer, classify, refusals};
pub use session::{Role, Security, client, config_has_login, insecure_refusal};
pub use zenohd_log::{LogLine, ZENOHD_DEFAULT_FILTER, ZenohdLog, child_filter};
