//! The run's logins: one for the learner and one per actor id, random, in TOML files only their
//! owner may read, and the Zenoh dictionary that checks them.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rand::Rng;
use serde::{Deserialize, Serialize};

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
/// ... and for actor `id`'s host: `ACTORS_DIR/actor-<id>.toml`, its login only (also for replicas
/// that take their ids at start: each gets the file of its id, DECISIONS 108).
pub const ACTORS_DIR: &str = "actors";
/// The learner's user name.
pub const LEARNER_USER: &str = "learner";
/// Characters of a generated password (alphanumeric: about 190 bits).
pub(super) const PASSWORD_LEN: usize = 32;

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
    /// Absent in the file an actor host gets (`actors/actor-<id>.toml`).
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

    /// The same run with only the actors' logins whose ids `keep` accepts (`actors/actor-<id>.toml`
    /// keeps one): an actor host never holds the learner's password.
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

/// Fails unless only the owner may read `path`.
pub(super) fn private(path: &Path) -> anyhow::Result<()> {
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

/// Writes `text` to `path` atomically (`fsio::write_private`): created 0600, never wider.
pub(super) fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    fsio::write_private(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}
