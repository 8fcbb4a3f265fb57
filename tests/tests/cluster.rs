//! The cluster under real conditions: the real `zenohd` router with the secured configs of
//! `broker-config/` (TLS, mutual TLS, user/password logins, the access-control list), real
//! `learner` and `actor` processes as its clients.
//!
//! * `secured_cluster_on_loopback`: everything on one loopback interface.
//! * `one_login_speaks_for_one_actor_through_zenohd`: actor 1's login cannot put or hold a token
//!   on actor 2's keys, and the router counts what it denies on its `/metrics`.
//! * `three_hosts_in_network_namespaces_survive_faults`: a router host, a learner host, two actor
//!   hosts and a rogue host, each a network namespace on one veth bridge (root only, as in CI);
//!   a cut link, a killed router, a `kill -9`ed learner and three kinds of rogue client, whose
//!   refusals the router's counter shows. It says on stderr what it cut and what recovered.
//!
//! Every test is bounded in time and removes what it made (processes, namespaces).

use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use system_tests::*;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const STARTUP: Duration = Duration::from_secs(60);

/// A line on stderr that the test harness does not capture (what was cut, what recovered).
fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "[cluster] {line}");
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Polls `read` until it gives at least `at_least`, or panics with `what` and the logs.
fn wait_value(
    what: &str,
    at_least: f64,
    timeout: Duration,
    mut read: impl FnMut() -> Option<f64>,
    logs: &[&Proc],
) -> f64 {
    wait_for(timeout, || read().filter(|&v| v >= at_least)).unwrap_or_else(|| {
        let logs: Vec<String> =
            logs.iter().map(|p| format!("{}:\n{}", p.log.display(), tail(&p.output(), 25))).collect();
        panic!("{what} never reached {at_least} (last {:?}) within {timeout:?}\n{}", read(), logs.join("\n"))
    })
}

/// The flags of a learner that is a client of the router: its run directory, Zenoh config and
/// credentials, and the small run's settings.
fn cluster_learner(run_dir: &Path, zenoh_config: &Path, credentials: &Path, run: &str) -> Vec<String> {
    let mut args: Vec<String> = ["--run-dir", "--zenoh-config", "--credentials"]
        .into_iter()
        .zip([run_dir, zenoh_config, credentials])
        .flat_map(|(flag, path)| [flag.to_string(), path.display().to_string()])
        .collect();
    args.extend(small_run(run));
    args
}

#[test]
fn secured_cluster_on_loopback() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("cluster");
    let port = free_port();
    let run = "systest-cluster";
    let c = secure_cluster(&dir, run, "127.0.0.1", port, true);
    let mut router =
        Proc::spawn(&zenohd(), &["-c".into(), c.router.display().to_string()], &dir.join("zenohd.log"));
    let up = wait_for(Duration::from_secs(20), || std::net::TcpStream::connect(("127.0.0.1", port)).ok());
    assert!(up.is_some(), "zenohd did not listen:\n{}", router.output());
    // learner and its two actors are all clients of the router (no peer listens anywhere); the
    // local actors get the learner's --credentials and the actor-side config
    let run_dir = dir.join("run");
    let mut args = cluster_learner(&run_dir, &c.learner, &c.credentials, run);
    args.extend(["--actors".into(), "2".into(), "--fresh".into()]);
    let mut l = Proc::spawn(&bin("learner"), &args, &dir.join("learner.log"));
    let metrics = read_endpoint(&run_dir.join("endpoints/learner"), STARTUP).expect("learner endpoint");
    let m = |name: &'static str, labels: &'static str| {
        let metrics = metrics.clone();
        move || scrape(&metrics, name, labels)
    };
    wait_value("actors alive", 2.0, STARTUP, m("mindbridge_actors_alive", ""), &[&l]);
    wait_value("experience received", 200.0, STARTUP, m("mindbridge_experience_received_total", ""), &[&l]);
    let a1 = read_endpoint(&run_dir.join("endpoints/actor-1"), STARTUP).expect("actor 1 endpoint");
    wait_value(
        "actor 1's DQN version",
        3.0,
        STARTUP,
        || scrape(&a1, "mindbridge_weights_version", "model=\"dqn\""),
        &[&l],
    );
    assert!(router.alive(), "zenohd died:\n{}", router.output());
    assert!(l.terminate(Duration::from_secs(30)).is_some_and(|s| s.success()), "{}", tail(&l.output(), 30));
    assert!(router.terminate(Duration::from_secs(10)).is_some());
}

// ---------------------------------------------------------------------------------------------
// One identity per actor, enforced by the router

/// The router as deployments run it: `zenohd -c ROUTER` under `zenohd-metrics`, which serves the
/// router's refusal counts on `metrics` (DECISIONS 109).
fn router_args(router: &Path, metrics: &str) -> Vec<String> {
    ["--metrics-addr", metrics, "--", zenohd().to_str().unwrap(), "-c", router.to_str().unwrap()]
        .map(String::from)
        .to_vec()
}

/// Waits until the router's `mindbridge_zenoh_refusals_total{kind}`, as `read(kind)` scrapes it,
/// is `more` above `from`; returns it.
fn refusals_rise(kind: &str, from: f64, more: f64, read: impl Fn(&str) -> Option<f64>, router: &Proc) -> f64 {
    let what = format!("the router's {kind} refusals");
    wait_value(&what, from + more, Duration::from_secs(10), || read(kind), &[router])
}

/// A Zenoh session of this test: a client of the router through `config` (a filled
/// broker-config client file), logged in as `user` with `password`.
fn session(config: &Path, user: &str, password: &str) -> zenoh::Result<zenoh::Session> {
    use zenoh::Wait;
    let mut cfg = zenoh::Config::from_file(config)?;
    cfg.insert_json5("transport/auth/usrpwd/user", &serde_json::json!(user).to_string())?;
    cfg.insert_json5("transport/auth/usrpwd/password", &serde_json::json!(password).to_string())?;
    cfg.insert_json5("connect/timeout_ms", "10000")?;
    zenoh::open(cfg).wait()
}

/// The keys of what `sub` received within `wait`.
fn received(sub: &zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>, wait: Duration) -> Vec<String> {
    let t0 = Instant::now();
    let mut keys = Vec::new();
    while let Ok(Some(s)) = sub.recv_timeout(wait.saturating_sub(t0.elapsed())) {
        keys.push(s.key_expr().to_string());
    }
    keys
}

#[test]
fn one_login_speaks_for_one_actor_through_zenohd() {
    use zenoh::Wait;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("identity");
    let (port, metrics) = (free_port(), format!("127.0.0.1:{}", free_port()));
    let run = "systest-identity";
    let c = secure_cluster(&dir, run, "127.0.0.1", port, true);
    for id in 0..2 {
        assert_eq!(logins(&c.actor_credentials(id)).len(), 1, "actor {id}'s file holds others' logins");
    }
    assert!(!c.secrets.join("actors.toml").exists(), "a file of every actor's login is still made");
    let mut router =
        Proc::spawn(&bin("zenohd-metrics"), &router_args(&c.router, &metrics), &dir.join("zenohd.log"));
    let up = wait_for(Duration::from_secs(20), || std::net::TcpStream::connect(("127.0.0.1", port)).ok());
    assert!(up.is_some(), "zenohd did not listen:\n{}", router.output());
    let refusals =
        |kind: &str| scrape(&metrics, "mindbridge_zenoh_refusals_total", &format!("kind=\"{kind}\""));
    let (acl0, auth0) = (refusals("acl").expect("the router's counter"), refusals("auth").unwrap());
    let password = |creds: &Path, user: &str| login_args(creds, user).pop().unwrap();

    let keys = proto::Keys::new(run).unwrap();
    let learner = session(&c.learner, "learner", &password(&c.learner_credentials, "learner")).unwrap();
    let experience = learner.declare_subscriber(keys.experience_all()).wait().unwrap();
    let stats = learner.declare_subscriber(keys.stats_all()).wait().unwrap();
    let tokens = learner.liveliness().declare_subscriber(keys.actors_all()).wait().unwrap();
    let actor1 = session(&c.actor, "actor-1", &password(&c.actor_credentials(1), "actor-1")).unwrap();

    // actor-1 speaks as actor 2 and then as itself, until its own batch arrives (the learner's
    // subscription takes a moment to reach it); one session keeps its order, so actor 2's would
    // have arrived first
    let mut got = Vec::new();
    let own = wait_for(Duration::from_secs(20), || {
        actor1.put(keys.experience(2), "as actor 2").wait().unwrap();
        actor1.put(keys.stats(2), "as actor 2").wait().unwrap();
        actor1.put(keys.experience(1), "as actor 1").wait().unwrap();
        actor1.put(keys.stats(1), "as actor 1").wait().unwrap();
        got.extend(received(&experience, Duration::from_millis(300)));
        got.contains(&keys.experience(1)).then_some(())
    });
    assert!(own.is_some(), "actor-1's own experience never reached the learner:\n{}", router.output());
    let got_stats = received(&stats, Duration::from_millis(500));
    got.extend(received(&experience, Duration::from_millis(500)));
    assert!(got.iter().all(|k| *k == keys.experience(1)), "actor-1 spoke for another actor: {got:?}");
    assert!(got_stats.contains(&keys.stats(1)), "{got_stats:?}");
    assert!(got_stats.iter().all(|k| *k == keys.stats(1)), "actor-1 spoke for another actor: {got_stats:?}");
    say(&format!(
        "actor-1's login: {} puts on experience/1 and stats/1 reached the learner's subscriber, none on experience/2 or stats/2",
        got.len() + got_stats.len()
    ));

    // ... nor may it hold actor 2's liveliness token, while its own is seen
    let _as2 = actor1.liveliness().declare_token(keys.actor_token(2)).wait().unwrap();
    let _as1 = actor1.liveliness().declare_token(keys.actor_token(1)).wait().unwrap();
    let mut seen = Vec::new();
    let own = wait_for(Duration::from_secs(10), || {
        seen.extend(received(&tokens, Duration::from_millis(300)));
        seen.contains(&keys.actor_token(1)).then_some(())
    });
    assert!(own.is_some(), "actor-1's own token was never seen: {seen:?}");
    seen.extend(received(&tokens, Duration::from_millis(500)));
    assert!(!seen.contains(&keys.actor_token(2)), "actor-1 held actor 2's token: {seen:?}");

    // the router counted what it denied, and a wrong password
    let acl = refusals_rise("acl", acl0, 1.0, refusals, &router);
    assert!(session(&c.actor, "actor-1", "not-the-password").is_err(), "a wrong password got in");
    let auth = refusals_rise("auth", auth0, 1.0, refusals, &router);
    say(&format!("the router counted {} acl and {} auth refusals on its /metrics", acl - acl0, auth - auth0));
    drop((actor1, learner));
    assert!(router.alive(), "zenohd died:\n{}", router.output());
    // zenohd has no handler for SIGTERM: it dies of it, and zenohd-metrics exits 128 + 15 after it
    let status = router.terminate(Duration::from_secs(10)).expect("zenohd-metrics stops on SIGTERM");
    assert_eq!(status.code(), Some(143), "{}", router.output());
}

// ---------------------------------------------------------------------------------------------
// Hosts in network namespaces

/// Hosts, each a network namespace with `eth0` on one bridge (in a switch namespace of its own):
/// host i is 10.213.0.(i+1)/24. Deleted on drop.
struct Net {
    prefix: String,
    hosts: Vec<String>,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip (iproute2)");
    assert!(out.status.success(), "ip {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

impl Net {
    fn new(hosts: &[&str]) -> Net {
        let prefix = format!("mb{}", std::process::id());
        let net = Net { prefix, hosts: hosts.iter().map(|h| h.to_string()).collect() };
        net.delete();
        let sw = net.switch();
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for (i, host) in hosts.iter().enumerate() {
            let ns = net.ns(host);
            let (h, s) = (format!("{}h{i}", net.prefix), net.switch_port(host));
            ip(&["netns", "add", &ns]);
            ip(&["link", "add", &h, "type", "veth", "peer", "name", &s]);
            ip(&["link", "set", &h, "netns", &ns]);
            ip(&["link", "set", &s, "netns", &sw]);
            ip(&["-n", &ns, "link", "set", &h, "name", "eth0"]);
            ip(&["-n", &ns, "addr", "add", &format!("{}/24", net.ip(host)), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &sw, "link", "set", &s, "master", "br0"]);
            ip(&["-n", &sw, "link", "set", &s, "up"]);
        }
        net
    }
    fn switch(&self) -> String {
        format!("{}-switch", self.prefix)
    }
    fn index(&self, host: &str) -> usize {
        self.hosts.iter().position(|h| h == host).unwrap_or_else(|| panic!("no host {host}"))
    }
    fn switch_port(&self, host: &str) -> String {
        format!("{}s{}", self.prefix, self.index(host))
    }
    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.prefix)
    }
    fn ip(&self, host: &str) -> String {
        format!("10.213.0.{}", self.index(host) + 1)
    }
    /// `program args` on `host`.
    fn spawn(&self, host: &str, program: &Path, args: &[String], log: &Path) -> Proc {
        let mut all = vec!["netns".to_string(), "exec".into(), self.ns(host), program.display().to_string()];
        all.extend_from_slice(args);
        Proc::spawn(Path::new("ip"), &all, log)
    }
    fn output(&self, host: &str, program: &Path, args: &[String]) -> std::process::Output {
        Command::new("ip").args(["netns", "exec", &self.ns(host)]).arg(program).args(args).output().unwrap()
    }
    /// One metric of the process serving on 127.0.0.1:`port` of `host`.
    fn scrape(&self, host: &str, port: u16, name: &str, labels: &str) -> Option<f64> {
        let args =
            ["-s".to_string(), "--max-time".into(), "3".into(), format!("http://127.0.0.1:{port}/metrics")];
        let out = self.output(host, Path::new("curl"), &args);
        metric(&String::from_utf8_lossy(&out.stdout), name, labels)
    }
    /// Cuts `host`'s cable: its switch port goes down, packets to and from it vanish.
    fn cut(&self, host: &str) {
        ip(&["-n", &self.switch(), "link", "set", &self.switch_port(host), "down"]);
    }
    fn restore(&self, host: &str) {
        ip(&["-n", &self.switch(), "link", "set", &self.switch_port(host), "up"]);
    }
    fn delete(&self) {
        for ns in self.hosts.iter().map(|h| self.ns(h)).chain([self.switch()]) {
            let _ = Command::new("ip").args(["netns", "del", &ns]).output();
        }
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        self.delete();
    }
}

const LEARNER_PORT: u16 = 9464;
const ACTOR_PORT: u16 = 9465;
const ROUTER_PORT: u16 = 9463;

/// What python/rogue_zenoh.py (eclipse-zenoh) managed from the rogue host.
fn rogue(net: &Net, router: &str, run: &str, extra: &[String]) -> serde_json::Value {
    let mut args = vec![
        python_script("rogue_zenoh.py").display().to_string(),
        "--connect".into(),
        format!("tls/{router}:7447"),
        "--run".into(),
        run.into(),
        "--seconds".into(),
        "3".into(),
    ];
    args.extend_from_slice(extra);
    let out = net.output("rogue", &python(), &args);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "rogue client failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("rogue output {text:?}: {e}"))
}

/// The logins in a credentials file (the learner's first, when it holds one).
fn logins(creds: &Path) -> Vec<toml::Value> {
    let v: toml::Value = toml::from_str(&std::fs::read_to_string(creds).unwrap()).unwrap();
    let actors = v.get("actor").and_then(|a| a.as_array()).cloned().unwrap_or_default();
    v.get("learner").cloned().into_iter().chain(actors).collect()
}

/// `--user USER --password P` for the rogue client, P read from the credentials file `creds`.
fn login_args(creds: &Path, user: &str) -> Vec<String> {
    let l = logins(creds).into_iter().find(|l| l["user"].as_str() == Some(user)).expect("a login");
    vec!["--user".into(), user.into(), "--password".into(), l["password"].as_str().unwrap().into()]
}

fn tls_args(certs: &Path, client: &str) -> Vec<String> {
    let f = |name: &str| certs.join(name).display().to_string();
    vec![
        "--ca".into(),
        f("ca.pem"),
        "--cert".into(),
        f(&format!("{client}.pem")),
        "--key".into(),
        f(&format!("{client}-key.pem")),
    ]
}

#[test]
fn three_hosts_in_network_namespaces_survive_faults() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let uid =
        Command::new("id").arg("-u").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if uid.ok().as_deref() != Some("0") && std::env::var_os("MINDBRIDGE_REQUIRE_NETNS").is_none() {
        // scripts/test (CI) runs as root and sets MINDBRIDGE_REQUIRE_NETNS, so there this never skips
        say("skipped: network namespaces need root (scripts/test runs this test as root)");
        return;
    }
    let t0 = Instant::now();
    let dir = scratch("netns");
    let run = "systest-netns";
    let net = Net::new(&["router", "learner", "actor0", "actor1", "rogue"]);
    let router_ip = net.ip("router");
    say(&format!(
        "hosts: router {router_ip}, learner {}, actors {} and {}, rogue {} (namespaces {}-*)",
        net.ip("learner"),
        net.ip("actor0"),
        net.ip("actor1"),
        net.ip("rogue"),
        net.prefix
    ));
    let c = secure_cluster(&dir, run, &router_ip, 7447, true);
    let learner_password = login_args(&c.credentials, "learner").pop().unwrap();
    for id in 0..2 {
        let own = std::fs::read_to_string(c.actor_credentials(id)).unwrap();
        assert!(!own.contains(&learner_password), "actor host {id} would hold the learner's password");
        assert_eq!(logins(&c.actor_credentials(id)).len(), 1, "actor host {id} holds others' logins");
    }
    say("secrets: the learner host gets learner.toml, each actor host only its own actors/actor-<id>.toml");
    say(
        "router: zenohd with TLS, mutual TLS, user/password logins and the run's access-control list, under zenohd-metrics",
    );
    let router_args = router_args(&c.router, &format!("127.0.0.1:{ROUTER_PORT}"));
    let mut router = net.spawn("router", &bin("zenohd-metrics"), &router_args, &dir.join("zenohd.log"));
    let listening = || {
        let out = net.output("router", Path::new("ss"), &["-Hltn".into(), "sport = :7447".into()]);
        (!out.stdout.is_empty()).then_some(())
    };
    assert!(
        wait_for(Duration::from_secs(20), listening).is_some(),
        "zenohd did not listen:\n{}",
        router.output()
    );

    let run_dir = dir.join("run");
    let mut learner_args = cluster_learner(&run_dir, &c.learner, &c.learner_credentials, run);
    learner_args.extend(["--metrics-addr".into(), format!("127.0.0.1:{LEARNER_PORT}")]);
    let mut fresh = learner_args.clone();
    fresh.push("--fresh".into());
    let mut learner = net.spawn("learner", &bin("learner"), &fresh, &dir.join("learner-1.log"));
    let config = run_dir.join("config.toml");
    assert!(wait_for(STARTUP, || config.exists().then_some(())).is_some(), "{}", learner.output());
    let mut actors: Vec<Proc> = (0..2)
        .map(|id| {
            let args: Vec<String> = vec![
                "--zenoh-config".into(),
                c.actor.display().to_string(),
                "--credentials".into(),
                c.actor_credentials(id).display().to_string(),
                "--config".into(),
                config.display().to_string(),
                "--id".into(),
                id.to_string(),
                "--num-actors".into(),
                "2".into(),
                "--metrics-addr".into(),
                format!("127.0.0.1:{ACTOR_PORT}"),
            ];
            net.spawn(&format!("actor{id}"), &bin("actor"), &args, &dir.join(format!("actor-{id}.log")))
        })
        .collect();
    let lm = |name: &str, labels: &str| net.scrape("learner", LEARNER_PORT, name, labels);
    let am = |id: u32, name: &str, labels: &str| net.scrape(&format!("actor{id}"), ACTOR_PORT, name, labels);
    let dqn = "model=\"dqn\"";
    wait_value("actors alive", 2.0, STARTUP, || lm("mindbridge_actors_alive", ""), &[&learner]);
    wait_value(
        "experience received",
        100.0,
        STARTUP,
        || lm("mindbridge_experience_received_total", ""),
        &[&learner],
    );
    wait_value(
        "actor 1's DQN version",
        3.0,
        STARTUP,
        || am(1, "mindbridge_weights_version", dqn),
        &[&learner],
    );
    say(&format!("up: learner and 2 actors train through the router ({:.0} s)", t0.elapsed().as_secs_f64()));

    // 1. actor1's cable cut for 30 s
    let lost_before = lm("mindbridge_batches_lost_total", "").unwrap();
    let dropped_before = lm("mindbridge_batches_dropped_total", "").unwrap();
    let steps_before = am(1, "mindbridge_env_steps_total", "").unwrap();
    net.cut("actor1");
    let cut_at = Instant::now();
    say("fault 1: cut actor1's link (its switch port down) for 30 s");
    let dropped =
        wait_for(Duration::from_secs(28), || lm("mindbridge_actors_alive", "").filter(|&v| v < 2.0));
    std::thread::sleep(Duration::from_secs(30).saturating_sub(cut_at.elapsed()));
    let steps_cut = am(1, "mindbridge_env_steps_total", "").unwrap();
    net.restore("actor1");
    // Whether the learner sees the actor leave depends on whether the router's session to it ends
    // within the cut: zenohd closes it once its queue to the actor stays full for 5 s, but a write
    // stuck on the dead TCP connection can hold the close until the link comes back (DECISIONS 78).
    // Not a requirement of the fault; the recovery below is.
    say(&format!(
        "  during the cut: {}; actor1 stepped on its last weights ({steps_before} → {steps_cut} env steps)",
        if dropped.is_some() {
            "the learner saw actor1 leave"
        } else {
            "the learner did not see actor1 leave (the router still held its session)"
        }
    ));
    assert!(steps_cut > steps_before + 50.0, "actor1 stopped stepping without its link");
    say("  link restored");
    wait_value(
        "actors alive after the cut",
        2.0,
        STARTUP,
        || lm("mindbridge_actors_alive", ""),
        &[&learner, &actors[1]],
    );
    let version = lm("mindbridge_weights_version", dqn).unwrap();
    wait_value(
        "actor1's DQN version after the cut",
        version,
        STARTUP,
        || am(1, "mindbridge_weights_version", dqn),
        &[&actors[1]],
    );
    // acknowledged delivery: what the cut kept from the learner comes again from actor1's outbox,
    // until the learner misses nothing and actor1 holds no more than what is on its way
    let settled = wait_for(STARTUP, || {
        let (missing, held) =
            (lm("mindbridge_batches_missing", "")?, am(1, "mindbridge_outbox", "unit=\"batches\"")?);
        (missing == 0.0 && held <= 4.0).then_some(held)
    });
    assert!(
        settled.is_some(),
        "the learner still misses {:?} batches and actor1 holds {:?} unacknowledged\n{}",
        lm("mindbridge_batches_missing", ""),
        am(1, "mindbridge_outbox", "unit=\"batches\""),
        tail(&actors[1].output(), 25)
    );
    let (lost, dropped) = (
        lm("mindbridge_batches_lost_total", "").unwrap(),
        lm("mindbridge_batches_dropped_total", "").unwrap(),
    );
    assert_eq!((lost, dropped), (lost_before, dropped_before), "the cut cost experience");
    say(&format!(
        "  recovered: actor1 rejoined by itself, has the learner's DQN version {version}, and re-sent {} batches: \
         none lost or dropped, none missing",
        am(1, "mindbridge_batches_resent_total", "").unwrap_or(0.0)
    ));

    // 2. the router killed and restarted
    let received = lm("mindbridge_experience_received_total", "").unwrap();
    let a0_version = am(0, "mindbridge_weights_version", dqn).unwrap();
    router.kill9();
    say("fault 2: killed zenohd (SIGKILL); restarting it in 3 s");
    std::thread::sleep(Duration::from_secs(3));
    router = net.spawn("router", &bin("zenohd-metrics"), &router_args, &dir.join("zenohd-2.log"));
    wait_value(
        "actors alive after the router restart",
        2.0,
        STARTUP,
        || lm("mindbridge_actors_alive", ""),
        &[&learner, &router],
    );
    wait_value(
        "experience after the router restart",
        received + 100.0,
        STARTUP,
        || lm("mindbridge_experience_received_total", ""),
        &[&learner],
    );
    wait_value(
        "actor0's DQN version after the router restart",
        a0_version + 1.0,
        STARTUP,
        || am(0, "mindbridge_weights_version", dqn),
        &[&actors[0]],
    );
    assert!(learner.alive() && actors.iter_mut().all(|a| a.alive()), "a process died with the router");
    say(
        "  recovered: learner and both actors reconnected on their own (same processes), experience and weights flow again",
    );

    // 3. the learner killed with kill -9 and restarted: it resumes from its checkpoint
    let latest = run_dir.join("checkpoints/LATEST");
    assert!(wait_for(Duration::from_secs(20), || latest.exists().then_some(())).is_some());
    let v_before = am(0, "mindbridge_weights_version", dqn).unwrap();
    learner.kill9();
    let steps = am(0, "mindbridge_env_steps_total", "").unwrap();
    say(&format!("fault 3: kill -9 the learner (actor0 at DQN version {v_before})"));
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        am(0, "mindbridge_env_steps_total", "").unwrap() > steps,
        "actor0 stopped stepping without its learner"
    );
    // what the dead learner broadcast last (a broadcast in flight at the kill has landed by now):
    // the resumed learner's checkpoint is older, and its versions must still go above it
    let v_dead = am(0, "mindbridge_weights_version", dqn).unwrap();
    learner = net.spawn("learner", &bin("learner"), &learner_args, &dir.join("learner-2.log"));
    let resumed = wait_for(STARTUP, || learner.output().contains("resumed").then_some(()));
    assert!(resumed.is_some(), "no resume line:\n{}", tail(&learner.output(), 20));
    let v_after = wait_value(
        "actor0's DQN version after the learner restart",
        v_dead + 1.0,
        STARTUP,
        || am(0, "mindbridge_weights_version", dqn),
        &[&learner],
    );
    say(&format!(
        "  recovered: the learner resumed from its checkpoint; weight versions continue upward ({v_before} → {v_dead} at the kill → {v_after})"
    ));

    // 4. rogue clients from the rogue host; the router counts what it refuses (DECISIONS 109)
    let rm = |kind: &str| {
        net.scrape("router", ROUTER_PORT, "mindbridge_zenoh_refusals_total", &format!("kind=\"{kind}\""))
    };
    let (auth0, acl0) = (rm("auth").expect("the router's refusal counter"), rm("acl").unwrap());
    let weights = dir.join("weights.bin");
    let with_learner =
        [login_args(&c.learner_credentials, "learner"), tls_args(&c.certs, "learner")].concat();
    let mut args = with_learner.clone();
    args.extend(["--dump-weights".into(), weights.display().to_string()]);
    let r = rogue(&net, &router_ip, run, &args);
    assert!(r["experience"].as_u64().unwrap() > 0, "the learner's own login received no experience: {r}");
    let mut msg =
        proto::decode_weights(&std::fs::read(&weights).unwrap(), &proto::Limits::default()).unwrap();
    msg.version += 1000;
    std::fs::write(&weights, proto::encode(&msg)).unwrap();
    let stop = hex(&proto::encode(&proto::Control::new(run, proto::ControlCommand::Stop)));
    let attack: Vec<String> =
        vec!["--weights-file".into(), weights.display().to_string(), "--ctl-hex".into(), stop];

    let r = rogue(&net, &router_ip, run, &[tls_args(&c.certs, "actor"), attack.clone()].concat());
    assert_eq!(r["connected"], false, "no login: {r}");
    let auth = refusals_rise("auth", auth0, 1.0, rm, &router);
    say(&format!(
        "rogue 1, the actors' certificate but no login: refused ({}); the router's mindbridge_zenoh_refusals_total{{kind=\"auth\"}} {auth0} → {auth}",
        r["error"]
    ));

    let r = rogue(
        &net,
        &router_ip,
        run,
        &[login_args(&c.actor_credentials(1), "actor-1"), tls_args(&c.certs, "actor"), attack.clone()]
            .concat(),
    );
    assert_eq!(r["connected"], true, "{r}");
    assert_eq!((r["experience"].as_u64(), r["stats"].as_u64()), (Some(0), Some(0)), "{r}");
    std::thread::sleep(Duration::from_secs(2));
    let v = am(0, "mindbridge_weights_version", dqn).unwrap();
    assert!(v < 1000.0, "the tampered weights reached actor0: version {v}");
    assert!(actors.iter_mut().all(|a| a.alive()), "an actor obeyed a rogue stop");
    let acl = refusals_rise("acl", acl0, 1.0, rm, &router);
    say(&format!(
        "rogue 2, actor-1's login: in, but read 0 experience and 0 stats; its tampered weights (version +1000) and its stop reached nobody (actor0 at version {v}); the router's kind=\"acl\" {acl0} → {acl}"
    ));

    let other = dir.join("other-ca");
    run_ok(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../broker-config/make-test-ca"),
        &[other.to_str().unwrap(), &router_ip],
    );
    let mut cross = tls_args(&other, "actor");
    cross[1] = c.certs.join("ca.pem").display().to_string(); // it trusts the router, but its own certificate is foreign
    let r = rogue(
        &net,
        &router_ip,
        run,
        &[login_args(&c.actor_credentials(1), "actor-1"), cross, attack].concat(),
    );
    assert_eq!(r["connected"], false, "a client certificate from another CA: {r}");
    say(&format!(
        "rogue 3, a valid login with a client certificate from another CA: refused by mutual TLS ({})",
        r["error"]
    ));

    assert!(router.alive(), "zenohd died:\n{}", router.output());
    assert!(
        learner.terminate(Duration::from_secs(30)).is_some_and(|s| s.success()),
        "{}",
        tail(&learner.output(), 30)
    );
    for a in &mut actors {
        a.terminate(Duration::from_secs(10));
    }
    say(&format!("all faults survived in {:.0} s; namespaces removed", t0.elapsed().as_secs_f64()));
}
