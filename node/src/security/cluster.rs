//! What `learner --make-credentials DIR` writes for a cluster: the logins split per host and the
//! router's config with the run's access-control list.

use std::path::{Path, PathBuf};

use anyhow::Context;
use proto::Keys;

use super::acl::acl;
use super::credentials::{
    ACTORS_DIR, CREDENTIALS_FILE, Credentials, LEARNER_FILE, actor_user, write_private,
};

/// The placeholder a router template uses for the directory `learner --make-credentials` writes.
pub const SECRETS_DIR: &str = "SECRETS_DIR";

/// What `learner --make-credentials DIR` writes for a cluster, every file mode 0600:
/// `DIR/credentials.toml` (every login: for one host that runs the learner and its actors),
/// `DIR/learner.toml` (the learner's login only), `DIR/actors/actor-<id>.toml` (one actor's: no
/// file holds two actors' logins without the learner's, DECISIONS 108),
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
    for (name, part) in [(CREDENTIALS_FILE, creds.clone()), (LEARNER_FILE, creds.only_learner())] {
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
