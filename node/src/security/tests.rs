use std::path::Path;

use proto::Keys;
use serde_json::json;

use super::credentials::PASSWORD_LEN;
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
        let msgs: Vec<&str> = r["messages"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
        let flows: Vec<&str> = r["flows"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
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
    assert_eq!(files.len(), 5, "{files:?}");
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
    // ... and no file speaks for two actor ids without the learner's login (DECISIONS 108)
    assert!(!out.join("actors.toml").exists());
    let shared = out.join("shared.toml");
    creds.only_actors(|_| true).write(&shared).unwrap();
    let err = format!("{:#}", client(false, Some(&shared), "r", Role::Actor(1), true).unwrap_err());
    assert!(err.contains("ids [0, 2]") && err.contains("actors/actor-1.toml"), "{err}");
    let all = out.join(CREDENTIALS_FILE);
    assert!(matches!(client(false, Some(&all), "r", Role::Actor(1), true), Ok(Security::Login(_))));
    let one = Credentials::load(&out.join(ACTORS_DIR).join("actor-2.toml")).unwrap();
    assert_eq!(one.actor(2).unwrap(), creds.actor(2).unwrap());
    let err = one.actor(1).unwrap_err().to_string();
    assert!(err.contains("actor ids 2, not 1"), "{err}");
    let join = true; // joining with a Zenoh config file
    let path = out.join(ACTORS_DIR).join("actor-2.toml");
    assert!(matches!(client(false, Some(&path), "r", Role::Actor(2), join), Ok(Security::Login(_))));
    let err = format!("{:#}", client(false, Some(&path), "r", Role::Learner, join).unwrap_err());
    assert!(err.contains("no learner login") && err.contains(LEARNER_FILE), "{err}");
    let err = format!("{:#}", client(false, Some(&path), "r", Role::Actor(0), join).unwrap_err());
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
