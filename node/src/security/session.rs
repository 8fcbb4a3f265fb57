//! How one process secures its Zenoh session: a listener that checks logins and enforces the list,
//! a client that logs in, or the explicit `--insecure`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::{Value, json};

use super::credentials::{ACTORS_DIR, CREDENTIALS_FILE, Credentials, Login, actor_user};

/// How a process's Zenoh session is secured.
#[derive(Clone, Debug)]
pub enum Security {
    /// No login, no access control: only with `--insecure`.
    Insecure,
    /// A listener (the embedded learner): accepts only the logins in `dictionary` and enforces
    /// `acl` on every session.
    Guard { dictionary: PathBuf, acl: Value },
    /// A client: logs in with this login.
    Login(Login),
    /// A Zenoh config file that sets its own login (cluster configs with credentials inside).
    FromFile,
}

impl Security {
    /// Applies this to a Zenoh config.
    pub fn apply(&self, cfg: &mut zenoh::Config) -> anyhow::Result<()> {
        let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
            cfg.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("setting Zenoh config {key}: {e}"))
        };
        match self {
            Security::Insecure | Security::FromFile => {}
            Security::Guard { dictionary, acl } => {
                set(
                    cfg,
                    "transport/auth/usrpwd/dictionary_file",
                    json!(dictionary.display().to_string()).to_string(),
                )?;
                set(cfg, "access_control", acl.to_string())?;
            }
            Security::Login(l) => {
                set(cfg, "transport/auth/usrpwd/user", json!(l.user).to_string())?;
                set(cfg, "transport/auth/usrpwd/password", json!(l.password).to_string())?;
            }
        }
        Ok(())
    }
}

/// Whose login a client process uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Learner,
    Actor(u32),
}

/// The security of a client process (an actor; the learner in a cluster; `learner --send-ctl`):
/// `--insecure`; or its login from `--credentials FILE`, which must be the run's; or, joining with
/// a Zenoh config file (`from_config_file`), whatever login that file sets (checked when the
/// config is made).
pub fn client(
    insecure: bool,
    credentials: Option<&Path>,
    run_id: &str,
    role: Role,
    from_config_file: bool,
) -> anyhow::Result<Security> {
    if insecure {
        return Ok(Security::Insecure);
    }
    let Some(path) = credentials else {
        if from_config_file {
            return Ok(Security::FromFile);
        }
        return Err(insecure_refusal(&format!("{role:?}")));
    };
    let creds = Credentials::load(path)?;
    anyhow::ensure!(
        creds.run_id == run_id,
        "{} holds the logins of run {:?}, but this is run {run_id:?}",
        path.display(),
        creds.run_id
    );
    if let Role::Actor(id) = role {
        only_own_login(&creds, id).with_context(|| format!("the credentials file {}", path.display()))?;
    }
    let login = match role {
        Role::Learner => creds.learner(),
        Role::Actor(id) => creds.actor(id),
    };
    Ok(Security::Login(login.with_context(|| format!("the credentials file {}", path.display()))?.clone()))
}

/// An actor refuses a file of several actors' logins without the learner's (DECISIONS 108): such a
/// file would let its host speak for other actor ids. A file with the learner's login is the one
/// host that runs the learner and its actors (`credentials.toml`), which holds every login anyway.
fn only_own_login(creds: &Credentials, id: u32) -> anyhow::Result<()> {
    let others: Vec<u32> = creds.actors.iter().map(|a| a.id).filter(|&a| a != id).collect();
    // one login for another id: `Credentials::actor` says which id the file is for
    anyhow::ensure!(
        creds.learner.is_some() || creds.actors.len() <= 1,
        "it holds the logins of other actors too (ids {others:?}), so this host could speak for them: \
         give actor {id} only its own login, {ACTORS_DIR}/{}.toml from `learner --make-credentials`",
        actor_user(id)
    );
    Ok(())
}

/// Whether a Zenoh config (a `--zenoh-config` file) logs in or checks logins by itself.
pub fn config_has_login(cfg: &zenoh::Config) -> bool {
    let set = |key: &str| cfg.get_json(key).is_ok_and(|v| v != "null" && !v.is_empty());
    set("transport/auth/usrpwd/user") || set("transport/auth/usrpwd/dictionary_file")
}

/// The error a process gives when it would open an unsecured session.
pub fn insecure_refusal(what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{what}: refusing to open a Zenoh session without authentication (SPEC §6). Pass --credentials FILE \
         (the learner writes RUN_DIR/{CREDENTIALS_FILE}; a cluster's comes from `learner --make-credentials`), \
         or --insecure to run open to anyone who can reach the endpoint"
    )
}
