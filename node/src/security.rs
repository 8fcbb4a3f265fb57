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
//!   per peer at warn level, whatever `RUST_LOG` says.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use anyhow::Context;
use proto::Keys;
use rand::Rng;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// The credentials file's name in a run directory.
pub const CREDENTIALS_FILE: &str = "credentials.toml";
/// `DIR/credentials.toml` if it exists: the default `--credentials` of a process that knows its
/// run directory (`learner --send-ctl`) or its run config's (an actor started by hand).
pub fn credentials_in(dir: &Path) -> Option<PathBuf> {
    Some(dir.join(CREDENTIALS_FILE)).filter(|p| p.exists())
}

/// The Zenoh user/password dictionary a listener reads (same directory, same mode).
pub const DICTIONARY_FILE: &str = "zenoh-users.txt";
/// What `learner --make-credentials` writes for the learner's host: its login only.
pub const LEARNER_FILE: &str = "learner.toml";
/// ... and for actor hosts that share one secret (replicas take their ids at start): every actor's
/// login, not the learner's. `ACTORS_DIR/actor-<id>.toml` holds one actor's.
pub const ACTORS_FILE: &str = "actors.toml";
pub const ACTORS_DIR: &str = "actors";
/// The learner's user name.
pub const LEARNER_USER: &str = "learner";
/// Characters of a generated password (alphanumeric: about 190 bits).
const PASSWORD_LEN: usize = 32;

/// One Zenoh user/password login.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Login {
    pub user: String,
    pub password: String,
}

impl std::fmt::Debug for Login {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Login {{ user: {:?}, password: <{} characters> }}", self.user, self.password.len())
    }
}

/// An actor's login.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorLogin {
    pub id: u32,
    #[serde(flatten)]
    pub login: Login,
}

/// The logins of one run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    pub run_id: String,
    /// Absent in the files an actor host gets (`actors.toml`, `actors/actor-<id>.toml`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learner: Option<Login>,
    /// By increasing id; the ids need not be contiguous (one actor's own file has one entry).
    #[serde(rename = "actor", default)]
    pub actors: Vec<ActorLogin>,
}

/// The user name of actor `id`.
pub fn actor_user(id: u32) -> String {
    format!("actor-{id}")
}

fn password() -> String {
    rand::rng().sample_iter(rand::distr::Alphanumeric).take(PASSWORD_LEN).map(char::from).collect()
}

impl Credentials {
    /// Fresh random logins for the learner and actors `0..actors`.
    pub fn generate(run_id: &str, actors: u32) -> Credentials {
        Credentials {
            run_id: run_id.into(),
            learner: Some(Login { user: LEARNER_USER.into(), password: password() }),
            actors: (0..actors)
                .map(|id| ActorLogin { id, login: Login { user: actor_user(id), password: password() } })
                .collect(),
        }
    }

    /// Reads `path`, refusing a file that its group or others may read.
    pub fn load(path: &Path) -> anyhow::Result<Credentials> {
        private(path)?;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the credentials file {}", path.display()))?;
        let creds: Credentials = toml::from_str(&text)
            .with_context(|| format!("the credentials file {} is malformed", path.display()))?;
        creds.check().with_context(|| format!("the credentials file {}", path.display()))?;
        Ok(creds)
    }

    fn check(&self) -> anyhow::Result<()> {
        proto::keys::run_id(&self.run_id).map_err(|e| anyhow::anyhow!("run_id: {e}"))?;
        let mut users = HashSet::new();
        for (i, a) in self.actors.iter().enumerate() {
            anyhow::ensure!(
                a.login.user == actor_user(a.id),
                "actor {} has the user {:?}",
                a.id,
                a.login.user
            );
            anyhow::ensure!(
                i == 0 || self.actors[i - 1].id < a.id,
                "actor entries must be in increasing order of id, each id once"
            );
        }
        if let Some(l) = &self.learner {
            anyhow::ensure!(
                l.user == LEARNER_USER,
                "the learner's user is {:?}, not {LEARNER_USER:?}",
                l.user
            );
        }
        anyhow::ensure!(self.learner.is_some() || !self.actors.is_empty(), "it holds no login");
        for l in self.logins() {
            // the dictionary is `user:password` lines
            let ok = |s: &str| !s.is_empty() && !s.contains([':', '\n', '\r']);
            anyhow::ensure!(
                ok(&l.user) && ok(&l.password),
                "user {:?}: empty or has ':' or a newline",
                l.user
            );
            anyhow::ensure!(users.insert(&l.user), "user {:?} appears twice", l.user);
        }
        Ok(())
    }

    /// Writes the file atomically with mode 0600 (a temporary file in the same directory, renamed).
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        let text = format!(
            "# Zenoh logins of mindbridge run {:?}: whoever reads this file can join the run.\n\
             # Keep it private (mode 0600). Made by the learner; each process reads its own entry.\n{}",
            self.run_id,
            toml::to_string(self).expect("credentials serialise")
        );
        write_private(path, &text)
    }

    /// `RUN_DIR/credentials.toml` if it exists (a resumed run keeps its logins, so actors that
    /// outlived a learner restart still get in), else new logins written there.
    pub fn load_or_create(run_dir: &Path, run_id: &str, actors: u32) -> anyhow::Result<Credentials> {
        let path = run_dir.join(CREDENTIALS_FILE);
        if path.exists() {
            let creds = Credentials::load(&path)?;
            anyhow::ensure!(
                creds.run_id == run_id
                    && creds.learner.is_some()
                    && (0..actors).all(|id| creds.actor(id).is_ok()),
                "{} is for run {:?} with {} actor logins, not run {run_id:?} with the learner's and {actors}: \
                 delete it to make new logins",
                path.display(),
                creds.run_id,
                creds.actors.len()
            );
            return Ok(creds);
        }
        let creds = Credentials::generate(run_id, actors);
        creds.write(&path)?;
        tracing::info!(path = %path.display(), actors, "made the run's Zenoh logins");
        Ok(creds)
    }

    /// Actor `id`'s login, or an error that says which ids the file admits.
    pub fn actor(&self, id: u32) -> anyhow::Result<&Login> {
        match self.actors.binary_search_by_key(&id, |a| a.id) {
            Ok(i) => Ok(&self.actors[i].login),
            Err(_) => Err(anyhow::anyhow!(
                "the credentials of run {:?} hold the logins of actor ids {}, not {id} \
                 (a cluster's come from `learner --make-credentials`; raise net.max_actors for more)",
                self.run_id,
                self.id_ranges()
            )),
        }
    }

    /// The learner's login, or an error that says which file to use instead.
    pub fn learner(&self) -> anyhow::Result<&Login> {
        self.learner.as_ref().ok_or_else(|| {
            anyhow::anyhow!(
                "they hold no learner login (an actor host's file): give the learner \
                 {LEARNER_FILE} or {CREDENTIALS_FILE} from `learner --make-credentials`"
            )
        })
    }

    /// Every login, the learner's first.
    pub fn logins(&self) -> impl Iterator<Item = &Login> {
        self.learner.iter().chain(self.actors.iter().map(|a| &a.login))
    }

    /// The actor ids, as ranges: `0..3, 7` (or `none`).
    fn id_ranges(&self) -> String {
        let mut parts: Vec<String> = Vec::new();
        let mut i = 0;
        while i < self.actors.len() {
            let mut j = i;
            while j + 1 < self.actors.len() && self.actors[j + 1].id == self.actors[j].id + 1 {
                j += 1;
            }
            let (a, b) = (self.actors[i].id, self.actors[j].id);
            parts.push(if a == b { a.to_string() } else { format!("{a}..{}", b + 1) });
            i = j + 1;
        }
        if parts.is_empty() { "none".into() } else { parts.join(", ") }
    }

    /// The same run with only the learner's login (`learner.toml`).
    pub fn only_learner(&self) -> Credentials {
        Credentials { run_id: self.run_id.clone(), learner: self.learner.clone(), actors: vec![] }
    }

    /// The same run with only the actors' logins whose ids `keep` accepts (`actors.toml`,
    /// `actors/actor-<id>.toml`): an actor host never holds the learner's password.
    pub fn only_actors(&self, keep: impl Fn(u32) -> bool) -> Credentials {
        Credentials {
            run_id: self.run_id.clone(),
            learner: None,
            actors: self.actors.iter().filter(|a| keep(a.id)).cloned().collect(),
        }
    }

    /// Zenoh's user/password dictionary: `user:password` lines.
    pub fn dictionary(&self) -> String {
        let mut out = String::new();
        for l in self.logins() {
            let _ = writeln!(out, "{}:{}", l.user, l.password);
        }
        out
    }

    /// Writes the dictionary beside `path`'s directory entry, mode 0600; returns its path.
    pub fn write_dictionary(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let path = dir.join(DICTIONARY_FILE);
        write_private(&path, &self.dictionary())?;
        Ok(path)
    }
}

/// The placeholder a router template uses for the directory `learner --make-credentials` writes.
pub const SECRETS_DIR: &str = "SECRETS_DIR";

/// What `learner --make-credentials DIR` writes for a cluster, every file mode 0600:
/// `DIR/credentials.toml` (every login: for one host that runs the learner and its actors),
/// `DIR/learner.toml` (the learner's login only), `DIR/actors.toml` (every actor's, not the
/// learner's: a secret shared by actor replicas), `DIR/actors/actor-<id>.toml` (one actor's),
/// `DIR/zenoh-users.txt` (the router's dictionary) and, from a router template, `DIR/router.json5`:
/// the template with `SECRETS_DIR` replaced by `DIR` and the run's access-control list added.
/// Refuses to overwrite existing logins.
pub fn make_cluster(
    dir: &Path,
    run_id: &str,
    actors: u32,
    router_template: Option<&Path>,
) -> anyhow::Result<Vec<PathBuf>> {
    let keys = Keys::new(run_id).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
    let creds_path = dir.join(CREDENTIALS_FILE);
    anyhow::ensure!(
        !creds_path.exists(),
        "{} exists: these are a run's logins, delete it yourself to make new ones",
        creds_path.display()
    );
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let dir = std::path::absolute(dir)?;
    let creds = Credentials::generate(run_id, actors);
    let mut written = Vec::new();
    for (name, part) in [
        (CREDENTIALS_FILE, creds.clone()),
        (LEARNER_FILE, creds.only_learner()),
        (ACTORS_FILE, creds.only_actors(|_| true)),
    ] {
        part.write(&dir.join(name))?;
        written.push(dir.join(name));
    }
    for id in 0..actors {
        creds
            .only_actors(|a| a == id)
            .write(&dir.join(ACTORS_DIR).join(format!("{}.toml", actor_user(id))))?;
    }
    written.push(dir.join(ACTORS_DIR));
    written.push(creds.write_dictionary(&dir)?);
    if let Some(template) = router_template {
        let text = std::fs::read_to_string(template)
            .with_context(|| format!("reading the router template {}", template.display()))?;
        let end =
            text.rfind('}').ok_or_else(|| anyhow::anyhow!("{} is not a JSON5 object", template.display()))?;
        let acl = serde_json::to_string_pretty(&acl(&keys, actors)).expect("JSON");
        let router = format!(
            "{}\n  // Written by `learner --make-credentials` for run {run_id:?}, actor ids 0..{actors} (SPEC §6):\n  \
             // actor i may put experience/i and stats/i, hold actors/i, subscribe to and query weights/**,\n  \
             // subscribe to ctl/**; only the learner may put weights/** and ctl/** and receive experience/**.\n  \
             access_control: {},\n{}",
            text[..end].trim_end().replace(SECRETS_DIR, &dir.display().to_string()),
            acl.replace('\n', "\n  "),
            &text[end..]
        );
        zenoh::Config::from_json5(&router).map_err(|e| {
            anyhow::anyhow!("the router config made from {} is invalid: {e}", template.display())
        })?;
        let path = dir.join("router.json5");
        write_private(&path, &router)?;
        written.push(path);
    }
    Ok(written)
}

/// Fails unless only the owner may read `path`.
fn private(path: &Path) -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path)
        .with_context(|| format!("reading the credentials file {}", path.display()))?;
    let mode = meta.permissions().mode() & 0o777;
    anyhow::ensure!(
        mode & 0o077 == 0,
        "{} may be read by others (mode {mode:o}): `chmod 600 {}` (or 400)",
        path.display(),
        path.display()
    );
    Ok(())
}

/// Writes `text` to `path` atomically; the file is created 0600 and never exists with wider mode.
fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // tempfile creates its files with mode 0600
    let mut tmp =
        tempfile::NamedTempFile::new_in(dir).with_context(|| format!("writing into {}", dir.display()))?;
    tmp.write_all(text.as_bytes())?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Every message kind Zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

/// Zenoh's `access_control` section for run `keys` with actor ids `0..actors` (SPEC §6), for the
/// process that enforces it: the embedded learner, or the cluster's `zenohd`.
///
/// Flows are seen from the enforcer: `ingress` is what a client sends it, `egress` what it sends a
/// client. Default: deny.
pub fn acl(keys: &Keys, actors: u32) -> Value {
    let k = |rest: &str| format!("{}/{}/{rest}", proto::keys::KEY_ROOT, keys.run());
    let rule = |id: String, flows: &[&str], messages: &[&str], key_exprs: Vec<String>| json!({ "id": id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": key_exprs });
    let mut rules = vec![
        // the learner: everything on the run's keys, both ways
        rule("learner".into(), &["ingress", "egress"], &ALL_MESSAGES, vec![k("**")]),
        // actors receive weights and control, and may subscribe to them
        rule("actors-receive".into(), &["egress"], &["put"], vec![k("weights/**"), k("ctl/**")]),
        rule(
            "actors-subscribe".into(),
            &["ingress"],
            &["declare_subscriber"],
            vec![k("weights/**"), k("ctl/**")],
        ),
        // ... and query the latest weights (the query in, the reply out)
        rule("actors-query".into(), &["ingress"], &["query"], vec![k("weights/**")]),
        rule("actors-reply".into(), &["egress"], &["reply"], vec![k("weights/**")]),
        // actors learn that the learner subscribes to what they publish, and where the latest
        // weights are served (declarations only: no experience or stats data ever flows to them)
        rule(
            "actors-see-declarations".into(),
            &["egress"],
            &["declare_subscriber", "declare_queryable"],
            vec![k("experience/**"), k("stats/**"), k("weights/**")],
        ),
    ];
    let mut subjects = vec![json!({ "id": "learner", "usernames": [LEARNER_USER] })];
    let mut policies = vec![json!({ "id": "learner", "rules": ["learner"], "subjects": ["learner"] })];
    let actor_users: Vec<String> = (0..actors).map(actor_user).collect();
    if !actor_users.is_empty() {
        subjects.push(json!({ "id": "actors", "usernames": actor_users }));
        policies.push(json!({
            "id": "actors",
            "rules": ["actors-receive", "actors-subscribe", "actors-query", "actors-reply", "actors-see-declarations"],
            "subjects": ["actors"],
        }));
    }
    for id in 0..actors {
        // actor `id` publishes under its own id only
        rules.push(rule(
            format!("actor-{id}-put"),
            &["ingress"],
            &["put"],
            vec![keys.experience(id), keys.stats(id)],
        ));
        rules.push(rule(
            format!("actor-{id}-token"),
            &["ingress"],
            &["liveliness_token"],
            vec![keys.actor_token(id)],
        ));
        subjects.push(json!({ "id": format!("actor-{id}"), "usernames": [actor_user(id)] }));
        policies.push(json!({
            "id": format!("actor-{id}"),
            "rules": [format!("actor-{id}-put"), format!("actor-{id}-token")],
            "subjects": [format!("actor-{id}")],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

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
/// a config file, whatever login that file sets (checked when the config is made).
pub fn client(
    insecure: bool,
    credentials: Option<&Path>,
    run_id: &str,
    role: Role,
    join: &crate::net::Join,
) -> anyhow::Result<Security> {
    if insecure {
        return Ok(Security::Insecure);
    }
    let Some(path) = credentials else {
        if matches!(join, crate::net::Join::File(_)) {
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
    let login = match role {
        Role::Learner => creds.learner(),
        Role::Actor(id) => creds.actor(id),
    };
    Ok(Security::Login(login.with_context(|| format!("the credentials file {}", path.display()))?.clone()))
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

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RefusalLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: tracing_subscriber::layer::Context<'_, S>) {
        let target = event.metadata().target();
        let mut msg = Message::default();
        event.record(&mut msg);
        let line = classify(target, &msg.0);
        let precomputing = PRECOMPUTING.with(|p| {
            let was = p.get();
            p.set(line == Line::Precomputing || (was && is_decision(&msg.0)));
            was
        });
        let Line::Refused(kind, what) = line else { return };
        if precomputing && kind == "acl" && is_decision(&msg.0) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_round_trip_privately_and_refuse_a_readable_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CREDENTIALS_FILE);
        let c = Credentials::generate("run-1", 3);
        assert_eq!(c.actors.len(), 3);
        assert_ne!(c.actor(0).unwrap().password, c.actor(1).unwrap().password);
        let learner = c.learner().unwrap().clone();
        assert_eq!(learner.password.len(), PASSWORD_LEN);
        c.write(&path).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(Credentials::load(&path).unwrap(), c);
        // a resumed run keeps its logins; a different run is an error that says what to do
        assert_eq!(Credentials::load_or_create(dir.path(), "run-1", 2).unwrap(), c);
        let err = Credentials::load_or_create(dir.path(), "run-2", 2).unwrap_err().to_string();
        assert!(err.contains("delete it"), "{err}");
        let err = c.actor(3).unwrap_err().to_string();
        assert!(err.contains("ids 0..3,") && err.contains("net.max_actors"), "{err}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = Credentials::load(&path).unwrap_err().to_string();
        assert!(err.contains("chmod 600"), "{err}");
        // the Debug form never shows a password
        assert!(!format!("{c:?}").contains(&learner.password));
        let dict = c.dictionary();
        assert_eq!(dict.lines().count(), 4);
        assert!(dict.starts_with(&format!("learner:{}\n", learner.password)));
    }

    #[test]
    fn a_tampered_credentials_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CREDENTIALS_FILE);
        let mut c = Credentials::generate("r", 2);
        c.actors[1].login.user = "actor-0".into();
        c.write(&path).unwrap();
        assert!(Credentials::load(&path).unwrap_err().to_string().contains("credentials file"));
        c.actors[1].login.user = "actor-1".into();
        c.actors[1].login.password = "a:b".into();
        c.write(&path).unwrap();
        let err = format!("{:#}", Credentials::load(&path).unwrap_err());
        assert!(err.contains("':'"), "{err}");
    }

    #[test]
    fn the_acl_gives_each_actor_its_own_keys_only() {
        let keys = Keys::new("r").unwrap();
        let acl = acl(&keys, 2);
        // zenoh accepts it
        let mut cfg = zenoh::Config::default();
        Security::Guard { dictionary: "/nonexistent".into(), acl: acl.clone() }.apply(&mut cfg).unwrap();
        let rules = acl["rules"].as_array().unwrap();
        let rule = |id: &str| rules.iter().find(|r| r["id"] == id).unwrap().clone();
        assert_eq!(
            rule("actor-1-put")["key_exprs"],
            json!(["mindbridge/r/experience/1", "mindbridge/r/stats/1"])
        );
        assert_eq!(rule("actor-1-put")["flows"], json!(["ingress"]));
        assert_eq!(acl["default_permission"], "deny");
        // no rule lets actors put weights or ctl, or receive experience
        for r in rules.iter().filter(|r| r["id"] != "learner") {
            let keys: Vec<&str> =
                r["key_exprs"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
            let msgs: Vec<&str> =
                r["messages"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
            let flows: Vec<&str> =
                r["flows"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
            if flows.contains(&"ingress") && msgs.contains(&"put") {
                assert!(keys.iter().all(|k| k.contains("/experience/") || k.contains("/stats/")), "{r}");
            }
            if flows.contains(&"egress") && msgs.contains(&"put") {
                assert!(keys.iter().all(|k| !k.contains("experience") && !k.contains("stats")), "{r}");
            }
        }
    }

    #[test]
    fn a_cluster_gets_logins_a_dictionary_and_a_router_config_with_the_acl() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("secrets");
        let template = Path::new(env!("CARGO_MANIFEST_DIR")).join("../broker-config/router.json5");
        let files = make_cluster(&out, "r", 3, Some(&template)).unwrap();
        assert_eq!(files.len(), 6, "{files:?}");
        let router = std::fs::read_to_string(out.join("router.json5")).unwrap();
        let cfg = zenoh::Config::from_json5(&router).unwrap();
        assert_eq!(cfg.get_json("access_control/enabled").unwrap(), "true");
        let dict = cfg.get_json("transport/auth/usrpwd/dictionary_file").unwrap();
        assert!(dict.contains(&out.display().to_string()) && dict.contains(DICTIONARY_FILE), "{dict}");
        let creds = Credentials::load(&out.join(CREDENTIALS_FILE)).unwrap();
        assert_eq!(creds.actors.len(), 3);
        // each host gets only its own: the learner's file has no actor's login, no actor file the learner's
        let learner = Credentials::load(&out.join(LEARNER_FILE)).unwrap();
        assert_eq!((learner.learner().unwrap(), learner.actors.len()), (creds.learner().unwrap(), 0));
        let actors = Credentials::load(&out.join(ACTORS_FILE)).unwrap();
        assert_eq!((&actors.learner, &actors.actors), (&None, &creds.actors));
        let one = Credentials::load(&out.join(ACTORS_DIR).join("actor-2.toml")).unwrap();
        assert_eq!(one.actor(2).unwrap(), creds.actor(2).unwrap());
        let err = one.actor(1).unwrap_err().to_string();
        assert!(err.contains("actor ids 2, not 1"), "{err}");
        let join = crate::net::Join::File("unused".into());
        let path = out.join(ACTORS_DIR).join("actor-2.toml");
        assert!(matches!(client(false, Some(&path), "r", Role::Actor(2), &join), Ok(Security::Login(_))));
        let err = format!("{:#}", client(false, Some(&path), "r", Role::Learner, &join).unwrap_err());
        assert!(err.contains("no learner login") && err.contains(LEARNER_FILE), "{err}");
        let err = format!("{:#}", client(false, Some(&path), "r", Role::Actor(0), &join).unwrap_err());
        assert!(err.contains("actor-2.toml") && err.contains("not 0"), "{err}");
        // never over existing logins
        let err = make_cluster(&out, "r", 3, None).unwrap_err().to_string();
        assert!(err.contains("delete it yourself"), "{err}");
    }

    #[test]
    fn zenoh_refusal_lines_are_classified() {
        let acl = REFUSAL_TARGETS[0].0;
        let refused = |kind, what: &str| Line::Refused(kind, what.to_string());
        assert_eq!(
            classify(
                acl,
                "ab12 on usernames=actor-1 is unauthorized to Put (ingress) on mindbridge/r/weights/dqn"
            ),
            refused("acl", "peer ab12 may not Put (ingress) on mindbridge/r/weights/dqn")
        );
        assert_eq!(
            classify(acl, "Using cached result: ab12 is unauthorized to Put (ingress) on k"),
            refused("acl", "peer ab12 may not Put (ingress) on k")
        );
        assert_eq!(classify(acl, "ab12 on x is authorized to Put (ingress) on k"), Line::Other);
        assert_eq!(classify(acl, "ACL (ingress): caching permissions for `k` ..."), Line::Precomputing);
        let auth = REFUSAL_TARGETS[1].0;
        assert_eq!(
            classify(auth, "UsrPwd extension - Recv OpenSyn. Invalid password. at /src/usrpwd.rs:424."),
            refused("auth", "a session's login was refused: Recv OpenSyn. Invalid password.")
        );
        assert_eq!(classify(auth, "New transport link accepted"), Line::Other);
    }
}
