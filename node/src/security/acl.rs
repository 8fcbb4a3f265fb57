//! Zenoh's `access_control` section for a run: what each role may do on which keys.

use proto::Keys;
use serde_json::{Value, json};

use super::credentials::{LEARNER_USER, actor_user};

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
        // ... and hears the learner's acknowledgements of its own batches only
        rules.push(rule(
            format!("actor-{id}-ack-subscribe"),
            &["ingress"],
            &["declare_subscriber"],
            vec![keys.ack(id)],
        ));
        rules.push(rule(format!("actor-{id}-ack"), &["egress"], &["put"], vec![keys.ack(id)]));
        rules.push(rule(
            format!("actor-{id}-token"),
            &["ingress"],
            &["liveliness_token"],
            vec![keys.actor_token(id)],
        ));
        subjects.push(json!({ "id": format!("actor-{id}"), "usernames": [actor_user(id)] }));
        policies.push(json!({
            "id": format!("actor-{id}"),
            "rules": [
                format!("actor-{id}-put"),
                format!("actor-{id}-ack-subscribe"),
                format!("actor-{id}-ack"),
                format!("actor-{id}-token"),
            ],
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
