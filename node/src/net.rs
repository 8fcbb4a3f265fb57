//! Opening a Zenoh session the way this system needs it: explicit endpoints, multicast scouting off
//! (a test on loopback must never find a stranger's session on the LAN), connect retries that never
//! give up (an actor may start before its learner, outlives it, and reconnects when it comes back).
//!
//! Three shapes:
//! * the embedded learner: a peer listening on `net.listen` (loopback by default);
//! * an actor of the embedded run: a client connecting to the learner's endpoint;
//! * a cluster: both read a JSON5 file (`broker-config/*.json5`) naming the `zenohd` router.
//!
//! Each shape is secured by a [`Security`] (SPEC §6): logins and the access-control list, or the
//! explicit `--insecure`.

use std::path::Path;

use anyhow::Context;
use zenoh::{Config, Session, Wait};

use crate::security::{Security, config_has_login, insecure_refusal};

/// How this process joins.
#[derive(Clone, Debug)]
pub enum Join {
    /// Peer mode, listening on these endpoints (the embedded learner).
    Listen(Vec<String>),
    /// Client mode, connecting to these endpoints (actors; learner or router at the other end).
    Connect(Vec<String>),
    /// A Zenoh JSON5 config file; multicast scouting is still forced off unless the file sets it.
    File(String),
}

impl Join {
    /// Whether the session is configured from a Zenoh config file (which may set its own login).
    pub fn is_file(&self) -> bool {
        matches!(self, Join::File(_))
    }
}

/// The Zenoh config for `join`, secured by `security`.
pub fn zenoh_config(join: &Join, security: &Security) -> anyhow::Result<Config> {
    let json = |v: &[String]| serde_json_list(v);
    let mut cfg = match join {
        Join::File(path) => Config::from_file(Path::new(path))
            .map_err(|e| anyhow::anyhow!("reading the Zenoh config {path}: {e}"))?,
        _ => Config::default(),
    };
    let set = |cfg: &mut Config, key: &str, value: &str| {
        cfg.insert_json5(key, value).map_err(|e| anyhow::anyhow!("setting Zenoh config {key} = {value}: {e}"))
    };
    match join {
        Join::Listen(eps) => {
            set(&mut cfg, "mode", "\"peer\"")?;
            set(&mut cfg, "listen/endpoints", &json(eps))?;
            set(&mut cfg, "connect/endpoints", "[]")?;
        }
        Join::Connect(eps) => {
            set(&mut cfg, "mode", "\"client\"")?;
            set(&mut cfg, "connect/endpoints", &json(eps))?;
            set(&mut cfg, "listen/endpoints", "[]")?;
        }
        Join::File(_) => {}
    }
    if !matches!(join, Join::File(_)) {
        set(&mut cfg, "scouting/multicast/enabled", "false")?;
        // never give up on the other side: a client's open waits (retrying with back-off up to 1 s)
        // until the learner answers, so an actor may start before its learner; once connected,
        // Zenoh reconnects by itself. (Zenoh 1.10 ignores exit_on_failure for clients: a timeout of
        // 0 would try once and fail.) A config file keeps its own connect policy.
        set(&mut cfg, "connect/timeout_ms", "-1")?;
        set(&mut cfg, "connect/exit_on_failure", "false")?;
        set(
            &mut cfg,
            "connect/retry",
            "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }",
        )?;
    }
    security.apply(&mut cfg)?;
    if matches!(security, Security::FromFile) && !config_has_login(&cfg) {
        return Err(insecure_refusal(&format!("{join:?} sets no transport.auth.usrpwd")));
    }
    Ok(cfg)
}

fn serde_json_list(v: &[String]) -> String {
    let items: Vec<String> = v.iter().map(|s| format!("\"{}\"", s.replace('"', ""))).collect();
    format!("[{}]", items.join(", "))
}

/// Opens the session (blocking).
pub fn open(join: &Join, security: &Security) -> anyhow::Result<Session> {
    let cfg = zenoh_config(join, security)?;
    if matches!(security, Security::Insecure) {
        tracing::warn!(
            "--insecure: this Zenoh session ({join:?}) has no login and no access control; anyone who \
             reaches it can read experience, push weights and stop actors"
        );
    }
    zenoh::open(cfg).wait().map_err(|e| anyhow::anyhow!("opening the Zenoh session ({join:?}): {e}")).context(
        "is the endpoint free (learner) / well-formed, e.g. tcp/127.0.0.1:7447? For a cluster pass --zenoh-config",
    )
}
