//! The system under real conditions: real `learner` and `actor` processes, real Zenoh sessions
//! over loopback TCP, real signals. Each test is bounded in time and stops what it started.
//! They run one at a time (a lock): on two cores, parallel multi-process tests would only measure
//! each other.

use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use system_tests::*;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const STARTUP: Duration = Duration::from_secs(60);

struct Learner {
    proc: Proc,
    metrics: String,
}

fn start_learner(dir: &Path, port: u16, actors: usize, run_id: &str, fresh: bool) -> Learner {
    start_learner_with(dir, port, actors, run_id, fresh, &[])
}

/// [`start_learner`] with `extra` overrides (`key=value`) after [`small_run`]'s.
fn start_learner_with(
    dir: &Path,
    port: u16,
    actors: usize,
    run_id: &str,
    fresh: bool,
    extra: &[&str],
) -> Learner {
    let _ = std::fs::remove_file(dir.join("endpoints/learner"));
    let mut args: Vec<String> = vec![
        "--run-dir".into(),
        dir.display().to_string(),
        "--listen".into(),
        format!("tcp/127.0.0.1:{port}"),
        "--actors".into(),
        actors.to_string(),
    ];
    if fresh {
        args.push("--fresh".into());
    }
    args.extend(small_run(run_id));
    args.extend(extra.iter().flat_map(|o| ["--set".to_string(), o.to_string()]));
    let log =
        dir.with_extension(format!("learner-{}.log", std::time::UNIX_EPOCH.elapsed().unwrap().as_millis()));
    let proc = Proc::spawn(&bin("learner"), &args, &log);
    let metrics = read_endpoint(&dir.join("endpoints/learner"), STARTUP)
        .unwrap_or_else(|| panic!("learner never wrote its metrics endpoint:\n{}", proc.output()));
    Learner { proc, metrics }
}

fn actor_endpoint(dir: &Path, id: u32) -> String {
    read_endpoint(&dir.join(format!("endpoints/actor-{id}")), STARTUP).expect("actor metrics endpoint")
}

fn actor_pid(dir: &Path, id: u32) -> u32 {
    read_endpoint(&dir.join(format!("endpoints/actor-{id}.pid")), STARTUP).unwrap().parse().unwrap()
}

fn wait_metric(addr: &str, name: &str, labels: &str, at_least: f64, timeout: Duration, log: &Proc) -> f64 {
    wait_for(timeout, || scrape(addr, name, labels).filter(|&v| v >= at_least)).unwrap_or_else(|| {
        panic!(
            "{name}{{{labels}}} at {addr} never reached {at_least} (last {:?}); log:\n{}",
            scrape(addr, name, labels),
            tail(&log.output(), 40)
        )
    })
}

/// Runs Debian's `prometheus` with deploy/prometheus.yml (`promtool check config` first), its
/// example targets replaced by this run's learner and actors, and checks through its HTTP API
/// that every process is `up` and that `mindbridge_env_steps_total` rises between two scrapes.
fn prometheus_scrapes(dir: &Path, learner: &str, actors: &[&str]) {
    let check = |file: &Path| {
        let out = std::process::Command::new("promtool")
            .args(["check", "config"])
            .arg(file)
            .output()
            .expect("promtool not found: run scripts/setup (it installs Debian's prometheus)");
        let said = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "promtool check config {}:\n{said}", file.display());
    };
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/prometheus.yml");
    check(&shipped);
    let quoted: Vec<String> = actors.iter().map(|a| format!("\"{a}\"")).collect();
    let text = std::fs::read_to_string(&shipped).unwrap();
    let cfg = text.replace("[\"127.0.0.1:9464\"]", &format!("[\"{learner}\"]")).replace(
        "[\"127.0.0.1:9465\", \"127.0.0.1:9466\", \"127.0.0.1:9467\", \"127.0.0.1:9468\"]",
        &format!("[{}]", quoted.join(", ")),
    );
    assert!(
        cfg.contains(learner) && actors.iter().all(|a| cfg.contains(a)),
        "deploy/prometheus.yml's example targets changed: update this test"
    );
    let file = dir.join("prometheus.yml");
    std::fs::write(&file, cfg).unwrap();
    check(&file);
    let addr = format!("127.0.0.1:{}", free_port());
    let args = vec![
        format!("--config.file={}", file.display()),
        format!("--storage.tsdb.path={}", dir.join("prometheus-data").display()),
        format!("--web.listen-address={addr}"),
    ];
    let mut prom = Proc::spawn(Path::new("prometheus"), &args, &dir.join("prometheus.log"));
    let query = |q: &str| -> Option<Vec<serde_json::Value>> {
        let body = http_get(&addr, &format!("/api/v1/query?query={q}"))?;
        let json = &body[body.find('{')?..=body.rfind('}')?];
        let v: serde_json::Value = serde_json::from_str(json).ok()?;
        v["data"]["result"].as_array().cloned()
    };
    let value = |r: &serde_json::Value| r["value"][1].as_str().and_then(|x| x.parse::<f64>().ok());
    let want = 1 + actors.len();
    const UP_BUT_ROUTER: &str = "up%7Bjob%21%3D%22mindbridge-router%22%7D"; // up{job!="mindbridge-router"}
    let up = wait_for(Duration::from_secs(60), || {
        // the shipped file's router job (zenohd-metrics) has no router in this run: `up` of the others
        query(UP_BUT_ROUTER).filter(|r| r.len() == want && r.iter().all(|x| value(x) == Some(1.0)))
    });
    let Some(up) = up else {
        let last = query(UP_BUT_ROUTER);
        let log = std::fs::read_to_string(dir.join("prometheus.log")).unwrap_or_default();
        prom.terminate(Duration::from_secs(10));
        panic!("Prometheus never saw all {want} targets up (last: {last:?}); its log:\n{}", tail(&log, 20));
    };
    for r in &up {
        eprintln!("prometheus: up{{job={}, instance={}}} = 1", r["metric"]["job"], r["metric"]["instance"]);
    }
    let steps = || query("sum(mindbridge_env_steps_total)").and_then(|r| r.first().and_then(value));
    let first =
        wait_for(Duration::from_secs(30), steps).expect("Prometheus has no mindbridge_env_steps_total");
    let later = wait_for(Duration::from_secs(30), || steps().filter(|&v| v > first));
    prom.terminate(Duration::from_secs(10));
    let later = later.unwrap_or_else(|| panic!("mindbridge_env_steps_total stayed at {first} in Prometheus"));
    eprintln!("prometheus: sum(mindbridge_env_steps_total) rose from {first} to {later}");
}

/// Every `mindbridge_*` series name in the `expr` of a panel target of deploy/grafana-dashboard.json.
fn dashboard_metrics() -> std::collections::BTreeSet<String> {
    fn exprs(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    match x {
                        serde_json::Value::String(e) if k == "expr" => out.push(e.clone()),
                        _ => exprs(x, out),
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|x| exprs(x, out)),
            _ => {}
        }
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/grafana-dashboard.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let json: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let mut all = Vec::new();
    exprs(&json, &mut all);
    let mut names = std::collections::BTreeSet::new();
    for e in &all {
        for (i, _) in e.match_indices("mindbridge_") {
            let rest = &e[i..];
            let end = rest.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(rest.len());
            names.insert(rest[..end].to_string());
        }
    }
    names
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[test]
fn learner_and_two_actors_train_over_zenoh() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("train");
    let port = free_port();
    // one greedy evaluation, the final one, so that TensorBoard gets its eval scalars too
    let final_eval = ["learner.eval_every=1000000", "learner.eval_episodes=4"];
    let mut l = start_learner_with(&dir, port, 2, "systest-train", true, &final_eval);
    let a0 = actor_endpoint(&dir, 0);
    let a1 = actor_endpoint(&dir, 1);

    // experience arrives and trains all three models
    wait_metric(&l.metrics, "mindbridge_experience_received_total", "", 200.0, STARTUP, &l.proc);
    wait_metric(&l.metrics, "mindbridge_updates_total", "model=\"dqn\"", 20.0, STARTUP, &l.proc);
    // the weights version advances on the actors (version 1 is the initial broadcast)
    for a in [&a0, &a1] {
        wait_metric(a, "mindbridge_weights_version", "model=\"dqn\"", 3.0, STARTUP, &l.proc);
    }
    let text = http_get(&l.metrics, "/metrics").unwrap();
    for name in [
        "mindbridge_experience_received_total",
        "mindbridge_experience_rejected_total",
        "mindbridge_replay_size",
        "mindbridge_updates_total",
        "mindbridge_update_duration_seconds_count",
        "mindbridge_loss",
        "mindbridge_weights_version",
        "mindbridge_policy_lag_count",
        "mindbridge_broadcast_bytes_total",
        "mindbridge_actors_alive",
        "mindbridge_env_steps_total",
        "mindbridge_batch_bytes_count",
    ] {
        assert!(text.contains(name), "learner metrics lack {name}:\n{text}");
    }
    assert_eq!(metric(&text, "mindbridge_actors_alive", ""), Some(2.0));
    assert!(metric(&text, "mindbridge_replay_size", "").unwrap() > 0.0);
    assert!(metric(&text, "mindbridge_broadcast_bytes_total", "").unwrap() > 10_000.0);
    assert_eq!(metric(&text, "mindbridge_experience_rejected_total", "reason=\"malformed\""), Some(0.0));
    assert_eq!(metric(&text, "mindbridge_batches_lost_total", ""), Some(0.0));
    let loss = metric(&text, "mindbridge_loss", "model=\"dqn\"").unwrap();
    assert!(loss.is_finite() && loss > 0.0, "DQN loss {loss}");
    // the frozen protocol: phase 1 wrote its models and report, the learner never updates them
    assert!(dir.join("pretrained/report.md").exists() && dir.join("pretrained/bridge.safetensors").exists());
    assert_eq!(metric(&text, "mindbridge_updates_total", "model=\"world_model\""), Some(0.0));
    let at = http_get(&a0, "/metrics").unwrap();
    for name in [
        "mindbridge_env_steps_total",
        "mindbridge_experience_sent_total",
        "mindbridge_inference_latency_seconds_count",
        "mindbridge_perspective_shift_latency_seconds_count",
        "mindbridge_batch_bytes_count",
        "mindbridge_episodes_total",
    ] {
        assert!(at.contains(name), "actor metrics lack {name}");
    }
    // every series the shipped Grafana dashboard queries is exported by the learner or an actor
    let exported =
        |name: &str| [&text, &at].iter().any(|t| t.lines().any(|l| l.split(['{', ' ']).next() == Some(name)));
    let queried = dashboard_metrics();
    assert!(queried.len() >= 20, "the dashboard queries only {} metrics: {queried:?}", queried.len());
    let missing: Vec<&String> = queried.iter().filter(|n| !exported(n)).collect();
    assert!(
        missing.is_empty(),
        "deploy/grafana-dashboard.json queries metrics no process exports: {missing:?}"
    );
    // a real Prometheus, configured from deploy/prometheus.yml, scrapes all three processes
    prometheus_scrapes(&dir, &l.metrics, &[&a0, &a1]);
    let inf = metric(&at, "mindbridge_inference_latency_seconds_sum", "").unwrap()
        / metric(&at, "mindbridge_inference_latency_seconds_count", "").unwrap();
    assert!(inf > 0.0 && inf < 1.0, "mean inference latency {inf} s");
    assert_eq!(http_get(&l.metrics, "/healthz").as_deref(), Some("ok\n"));
    // returns are recorded
    let rows = wait_for(STARTUP, || {
        let n = std::fs::read_to_string(dir.join("returns.csv")).ok()?.lines().count();
        (n > 5).then_some(n)
    });
    assert!(rows.is_some(), "returns.csv stayed empty");
    // the loop's stage seconds are exported while it runs (every learner.progress_every_s)
    let update = "stage=\"update\"";
    wait_metric(
        &l.metrics,
        "mindbridge_learner_loop_seconds_total",
        update,
        f64::MIN_POSITIVE,
        STARTUP,
        &l.proc,
    );
    // graceful stop: the learner stops its actors and exits 0 with a final checkpoint
    let status = l.proc.terminate(Duration::from_secs(30)).expect("learner did not stop on SIGTERM");
    assert!(status.success(), "learner exit {status:?}:\n{}", tail(&l.proc.output(), 30));
    assert!(dir.join("checkpoints/LATEST").exists());
    assert!(dir.join("returns.png").exists());
    // the machine-readable end of the run: counts and the loop's wall time by stage
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"))
            .unwrap();
    assert_eq!(summary["reason"], "signal");
    assert!(summary["env_steps"].as_u64().unwrap() > 0 && summary["dqn_updates"].as_u64().unwrap() >= 20);
    let stages = summary["stages"].as_object().unwrap();
    for stage in
        ["experience", "reports", "pace", "update", "broadcast", "housekeeping", "idle", "progress", "finish"]
    {
        assert!(
            stages[stage].as_f64().is_some_and(|s| s >= 0.0),
            "summary.json lacks stage {stage}: {summary}"
        );
    }
    let charged: f64 = stages.values().map(|v| v.as_f64().unwrap()).sum();
    let loop_s = summary["loop_seconds"].as_f64().unwrap();
    assert!(
        stages["update"].as_f64().unwrap() > 0.0 && charged >= loop_s * 0.99,
        "stages {charged} s of a {loop_s} s loop"
    );
    tensorboard_reads_every_scalar(&dir);
    let pid0 = actor_pid(&dir, 0);
    assert!(
        wait_for(Duration::from_secs(10), || (!pid_alive(pid0)).then_some(())).is_some(),
        "actor 0 survived the stop"
    );
}

/// TensorBoard's own reader (`python/tb_read.py`) loads the learner's `RUN/tb/`: every tag the
/// learner writes under the frozen protocol (the world model and bridge never train, so they have
/// no loss), each with non-decreasing env steps and finite values, and `train/return` holds every
/// episode of returns.csv with its exact value.
fn tensorboard_reads_every_scalar(dir: &Path) {
    let tb = dir.join("tb");
    let out = gridworld::reference::run_script("tb_read.py", &[&tb.display().to_string()], vec![])
        .unwrap_or_else(|e| {
            panic!("TensorBoard's reader (the tensorboard package in the reference venv): {e}")
        });
    let all: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let tags = all[tb.display().to_string()].as_object().expect("one directory read").clone();
    let expected = [
        "train/return",
        "train/median_return",
        "train/escort_rate",
        "eval/mean_return",
        "eval/median_return",
        "eval/escort_rate",
        "loss/td",
        "rate/env_steps_per_s",
        "rate/dqn_updates_per_s",
        "weights/version",
        "actors/policy_lag",
    ];
    let found: Vec<&String> = tags.keys().collect();
    let mut want: Vec<&str> = expected.to_vec();
    want.sort();
    assert_eq!(found, want, "the tags in {}", tb.display());
    for (tag, events) in &tags {
        let events: Vec<(u64, f64)> = events
            .as_array()
            .unwrap()
            .iter()
            .map(|e| (e[0].as_u64().unwrap(), e[1].as_f64().unwrap_or(f64::NAN)))
            .collect();
        assert!(!events.is_empty(), "{tag} has no events");
        assert!(events.windows(2).all(|w| w[0].0 <= w[1].0), "{tag}: steps go back: {events:?}");
        assert!(events.iter().all(|e| e.1.is_finite()), "{tag}: {events:?}");
    }
    let returns = std::fs::read_to_string(dir.join("returns.csv")).unwrap();
    let column = returns.lines().next().unwrap().split(',').position(|c| c == "return").unwrap();
    let csv: Vec<f64> = returns
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(column).unwrap().parse::<f32>().unwrap() as f64)
        .collect();
    let tb_returns: Vec<f64> =
        tags["train/return"].as_array().unwrap().iter().map(|e| e[1].as_f64().unwrap()).collect();
    assert_eq!(tb_returns, csv, "train/return against returns.csv");
    let versions = &tags["weights/version"];
    assert!(
        versions.as_array().unwrap().last().unwrap()[1].as_f64().unwrap() >= 3.0,
        "weights/version {versions}"
    );
}

fn state(dir: &Path) -> serde_json::Value {
    let latest = std::fs::read_to_string(dir.join("checkpoints/LATEST")).unwrap();
    let text =
        std::fs::read_to_string(dir.join("checkpoints").join(latest.trim()).join("state.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn killed_actors_restart_and_a_killed_learner_resumes() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("faults");
    let port = free_port();
    let mut l = start_learner(&dir, port, 2, "systest-faults", true);
    wait_metric(&l.metrics, "mindbridge_actors_alive", "", 2.0, STARTUP, &l.proc);
    wait_metric(&l.metrics, "mindbridge_weights_version", "model=\"dqn\"", 3.0, STARTUP, &l.proc);

    // kill -9 an actor: membership drops, training goes on, the restarted actor has the latest weights
    let old_pid = actor_pid(&dir, 0);
    let _ = std::fs::remove_file(dir.join("endpoints/actor-0"));
    signal(old_pid, 9);
    let dropped = wait_for(Duration::from_secs(20), || {
        scrape(&l.metrics, "mindbridge_actors_alive", "").filter(|&v| v < 2.0)
    });
    assert!(dropped.is_some(), "actors_alive never dropped after kill -9");
    let updates = scrape(&l.metrics, "mindbridge_updates_total", "model=\"dqn\"").unwrap();
    wait_metric(&l.metrics, "mindbridge_actor_restarts_total", "", 1.0, Duration::from_secs(20), &l.proc);
    wait_metric(&l.metrics, "mindbridge_actors_alive", "", 2.0, STARTUP, &l.proc);
    let a0 = actor_endpoint(&dir, 0);
    let learner_version = scrape(&l.metrics, "mindbridge_weights_version", "model=\"dqn\"").unwrap();
    wait_metric(
        &a0,
        "mindbridge_weights_version",
        "model=\"dqn\"",
        learner_version,
        Duration::from_secs(10),
        &l.proc,
    );
    wait_metric(&l.metrics, "mindbridge_updates_total", "model=\"dqn\"", updates + 5.0, STARTUP, &l.proc);
    assert_ne!(actor_pid(&dir, 0), old_pid);

    // kill -9 the learner: its actors go with it (no orphans)
    wait_for(Duration::from_secs(20), || dir.join("checkpoints/LATEST").exists().then_some(()));
    let pids = [actor_pid(&dir, 0), actor_pid(&dir, 1)];
    assert_eq!(actor_processes(&dir), {
        let mut p = pids.to_vec();
        p.sort();
        p
    });
    // what the learner holds when it dies: its replay log keeps it all, checkpoint or not
    let replay_before = scrape(&l.metrics, "mindbridge_replay_size", "").unwrap();
    let batches_before = scrape(&l.metrics, "mindbridge_batches_received_total", "").unwrap();
    l.proc.kill9();
    let saved = state(&dir);
    let gone = wait_for(Duration::from_secs(20), || actor_processes(&dir).is_empty().then_some(()));
    assert!(gone.is_some(), "the killed learner's actors outlived it: {:?}", actor_processes(&dir));

    // the same command again resumes from the checkpoint with exactly its 2 actors, on the replay
    // it had and counting what it had received after the checkpoint
    let mut l2 = start_learner(&dir, port, 2, "systest-faults", false);
    let status_events = |event: &str| -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(dir.join("status.jsonl")).unwrap_or_default();
        let records = text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok());
        records.filter(|r| r["event"] == event && r["pid"] == l2.proc.pid()).collect()
    };
    let resumed = wait_for(STARTUP, || status_events("resumed").pop()).expect("a resumed status line");
    assert!(
        resumed["replay"].as_f64().unwrap() >= replay_before,
        "replay after the resume {resumed} < {replay_before} before the kill"
    );
    assert!(scrape(&l2.metrics, "mindbridge_batches_received_total", "").unwrap() >= batches_before);
    let first =
        wait_for(STARTUP, || status_events("first_update").pop()).expect("a first_update status line");
    assert!(first["replay"].as_f64().unwrap() >= replay_before, "first update on {first}");
    eprintln!("[faults] replay {replay_before} before the kill, after the resume {resumed}; {first}");
    let saved_version = saved["counters"]["version"].as_f64().unwrap();
    let saved_steps = saved["counters"]["env_steps"].as_f64().unwrap();
    let saved_dqn = saved["counters"]["dqn_updates"].as_f64().unwrap();
    assert!(l2.proc.alive());
    let v = wait_metric(
        &l2.metrics,
        "mindbridge_weights_version",
        "model=\"dqn\"",
        saved_version + 1.0,
        STARTUP,
        &l2.proc,
    );
    assert!(v >= saved_version + 1.0);
    // counters continue, and new experience from the new actors adds to them
    wait_metric(&l2.metrics, "mindbridge_env_steps_total", "", saved_steps + 100.0, STARTUP, &l2.proc);
    wait_metric(&l2.metrics, "mindbridge_updates_total", "model=\"dqn\"", saved_dqn + 1.0, STARTUP, &l2.proc);
    wait_metric(&l2.metrics, "mindbridge_actors_alive", "", 2.0, STARTUP, &l2.proc);
    assert!(l2.proc.output().contains("resumed"), "no resume line:\n{}", tail(&l2.proc.output(), 20));
    let now = actor_processes(&dir);
    assert_eq!(now.len(), 2, "a resumed `--actors 2` run has {} actor processes: {now:?}", now.len());
    assert!(now.iter().all(|p| !pids.contains(p)), "an old actor survived: {now:?} vs {pids:?}");
    // the actors continued their sequences (ledger), so the batches lost to both kills are counted
    wait_metric(
        &l2.metrics,
        "mindbridge_batches_received_total",
        "",
        saved["counters"]["batches"].as_f64().unwrap() + 20.0,
        STARTUP,
        &l2.proc,
    );

    // a clean stop leaves no actor behind, and every batch sent arrived once
    let status = l2.proc.terminate(Duration::from_secs(30)).expect("restarted learner did not stop");
    assert!(status.success());
    assert!(actor_processes(&dir).is_empty(), "actors left after a clean stop: {:?}", actor_processes(&dir));
    let end = state(&dir);
    let c = &end["counters"];
    assert!(c["version"].as_f64().unwrap() > saved_version);
    assert_eq!(c["rejected"].as_object().map_or(0, |m| m.len()), 0, "rejections: {c}");
    let sent: u64 = (0..2)
        .map(|id| {
            let text = std::fs::read_to_string(dir.join(format!("ledger/actor-{id}.seq"))).unwrap();
            text.trim().parse::<u64>().unwrap() + 1
        })
        .sum();
    let count = |key: &str| c[key].as_u64().unwrap_or_else(|| panic!("counters.{key} in {c}"));
    let (received, lost, dropped) = (count("batches"), count("batches_lost"), count("batches_dropped"));
    // acknowledged delivery: the batches in flight at both kills were sent again, none is missing
    let missing: u64 = c["sequences"]
        .as_object()
        .unwrap()
        .values()
        .map(|s| s["ahead"].as_array().map_or(0, |a| a.len() as u64))
        .sum();
    eprintln!(
        "[faults] sent {sent} batches, received {received}, lost {lost}, dropped {dropped}, held out of order {missing}, duplicates {}",
        count("duplicates")
    );
    assert_eq!((sent, lost, dropped, missing), (received, 0, 0, 0), "every batch sent arrived once: {c}");
}

fn logins(run_dir: &Path) -> std::collections::BTreeMap<String, String> {
    let text = std::fs::read_to_string(run_dir.join("credentials.toml")).expect("the run's credentials.toml");
    let v: toml::Value = toml::from_str(&text).unwrap();
    let mut out = std::collections::BTreeMap::new();
    for l in std::iter::once(&v["learner"]).chain(v["actor"].as_array().unwrap()) {
        out.insert(l["user"].as_str().unwrap().to_string(), l["password"].as_str().unwrap().to_string());
    }
    out
}

/// A raw Zenoh client (not our node crate) connected to the learner, logged in as `user` of the run
/// in `run_dir`.
fn raw_client(port: u16, run_dir: &Path, user: &str) -> zenoh::Session {
    use zenoh::Wait;
    let password = logins(run_dir)[user].clone();
    let mut cfg = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        // the learner may still be opening its listener (its metrics endpoint comes first): retry
        // for up to 30 s, as an actor does, instead of a client's default single attempt
        ("connect/timeout_ms", "30000".into()),
        ("scouting/multicast/enabled", "false".into()),
        ("transport/auth/usrpwd/user", format!("{user:?}")),
        ("transport/auth/usrpwd/password", format!("{password:?}")),
    ] {
        cfg.insert_json5(k, &v).unwrap();
    }
    zenoh::open(cfg).wait().unwrap()
}

fn task_batch(run: &str, actor: u32, seed: u64) -> proto::ExperienceBatch {
    // the frozen protocol's observations carry (b_0, b̂): 2·N·K = 128 beliefs each
    let shape = proto::BatchShape { num_envs: 4, steps: 4, view_size: 5, horizon: 8, belief_dim: 128 };
    let mut b = proto::sample::experience(shape, seed);
    b.run_id = run.into();
    b.actor_id = actor;
    b
}

#[test]
fn bad_input_is_rejected_counted_and_survived() {
    use zenoh::Wait;
    use zenoh::qos::CongestionControl;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("badinput");
    let port = free_port();
    let run = "systest-bad";
    let mut l = start_learner(&dir, port, 0, run, true);
    // bad input from clients that logged in as actors 5, 6 and 7 (each may put on its own key only)
    let sessions: Vec<zenoh::Session> =
        (5..8).map(|id| raw_client(port, &dir, &format!("actor-{id}"))).collect();
    let put = |actor: u32, bytes: Vec<u8>| {
        sessions[actor as usize - 5]
            .put(format!("mindbridge/{run}/experience/{actor}"), bytes)
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
    };
    // enough valid batches for training to start
    for seq in 0..40 {
        let mut b = task_batch(run, 5, seq);
        b.seq = seq;
        put(5, proto::encode(&b));
    }
    wait_metric(&l.metrics, "mindbridge_experience_received_total", "", 64.0, STARTUP, &l.proc);
    let good = proto::encode(&task_batch(run, 6, 1));
    put(6, b"garbage, not a batch".to_vec()); // its first two bytes read as schema 24935
    let mut schema_then_garbage = proto::SCHEMA_VERSION.to_le_bytes().to_vec();
    schema_then_garbage.extend_from_slice(b"then garbage");
    put(6, schema_then_garbage);
    put(6, good[..good.len() / 2].to_vec());
    let mut trailing = good.clone();
    trailing.extend_from_slice(&[0, 1, 2]);
    put(6, trailing);
    let mut wrong_schema = good.clone();
    wrong_schema[0] = 9; // the schema is the first field, u16 little-endian
    put(6, wrong_schema);
    let mut nan = task_batch(run, 6, 2);
    nan.obs.reward[3] = f32::NAN;
    put(6, proto::encode(&nan));
    let mut bad_action = task_batch(run, 6, 3);
    bad_action.action[0] = 9;
    put(6, proto::encode(&bad_action));
    put(6, vec![0u8; 17 << 20]); // over the 16 MiB experience limit
    put(6, proto::encode(&task_batch("another-run", 6, 4)));
    put(7, proto::encode(&task_batch(run, 8, 5))); // actor id does not match its key
    for (reason, n) in [
        ("malformed", 2.0),
        ("trailing_bytes", 1.0),
        ("wrong_schema", 2.0),
        ("non_finite", 1.0),
        ("invalid", 1.0),
        ("too_large", 1.0),
        ("wrong_run", 1.0),
        ("unknown_actor", 1.0),
    ] {
        wait_metric(
            &l.metrics,
            "mindbridge_experience_rejected_total",
            &format!("reason=\"{reason}\""),
            n,
            Duration::from_secs(30),
            &l.proc,
        );
    }
    // nothing bad entered: received counts only the 40 valid batches; training goes on
    let received = scrape(&l.metrics, "mindbridge_experience_received_total", "").unwrap();
    let updates = scrape(&l.metrics, "mindbridge_updates_total", "model=\"dqn\"").unwrap();
    for seq in 40..60 {
        let mut b = task_batch(run, 5, seq);
        b.seq = seq;
        put(5, proto::encode(&b));
    }
    wait_metric(&l.metrics, "mindbridge_experience_received_total", "", received + 1.0, STARTUP, &l.proc);
    wait_metric(&l.metrics, "mindbridge_updates_total", "model=\"dqn\"", updates + 5.0, STARTUP, &l.proc);
    assert!(l.proc.alive(), "the learner died on bad input");
    let log = l.proc.output();
    assert!(log.contains("rejected experience"), "rejections are not logged");
    // logged once per reason and peer, not once per message
    assert!(log.matches("wrong_schema").count() <= 2, "{log}");
    drop(sessions);
    assert!(l.proc.terminate(Duration::from_secs(30)).is_some_and(|s| s.success()));
}

/// What python/rogue_zenoh.py (eclipse-zenoh from PyPI) managed against the run: one JSON object.
fn rogue(
    port: u16,
    run: &str,
    login: Option<(&str, &str)>,
    ctl_hex: Option<&str>,
    weights: &Path,
) -> serde_json::Value {
    let mut cmd = std::process::Command::new(python());
    cmd.arg(python_script("rogue_zenoh.py")).args([
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--run",
        run,
    ]);
    cmd.args(["--seconds", "3"]).arg("--weights-file").arg(weights);
    if let Some(ctl) = ctl_hex {
        cmd.args(["--ctl-hex", ctl]);
    }
    if let Some((user, password)) = login {
        cmd.args(["--user", user, "--password", password]);
    }
    let out = cmd.output().expect("running the reference venv's python");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "rogue client failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("rogue output {text:?}: {e}"))
}

/// The attack of issue 10: the run's latest DQN weights, fetched from the learner's queryable, with
/// their version raised by 1000 (a valid message an actor would apply and then keep, every later
/// broadcast being older).
fn tampered_weights(port: u16, run_dir: &Path, run: &str) -> Vec<u8> {
    use zenoh::Wait;
    let session = raw_client(port, run_dir, "learner");
    let replies = session.get(format!("mindbridge/{run}/weights/dqn/latest")).wait().unwrap();
    let reply = replies.recv_timeout(Duration::from_secs(10)).unwrap().expect("a latest-weights reply");
    let bytes = reply.result().expect("weights").payload().to_bytes().to_vec();
    let mut msg = proto::decode_weights(&bytes, &proto::Limits::default()).unwrap();
    msg.version += 1000;
    proto::encode(&msg)
}

#[test]
fn the_default_run_refuses_strangers_and_wrong_roles() {
    use std::os::unix::fs::PermissionsExt;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("security");
    let port = free_port();
    let run = "systest-sec";
    // neither process opens an unsecured session unless told to
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut args = vec!["--connect".to_string(), ep.clone(), "--max-steps".into(), "1".into()];
    args.extend(small_run(run));
    let out = std::process::Command::new(bin("actor")).args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--insecure") && err.contains("--credentials"), "{err}");
    let mut ctl = vec!["--send-ctl".to_string(), "stop".into(), "--connect".into(), ep.clone()];
    ctl.extend(small_run(run));
    let out = std::process::Command::new(bin("learner")).args(&ctl).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--insecure"));

    // the README's default command: the run makes its own logins, private to its owner
    let l = start_learner(&dir, port, 1, run, true);
    let a0 = actor_endpoint(&dir, 0);
    wait_metric(&a0, "mindbridge_weights_version", "model=\"dqn\"", 2.0, STARTUP, &l.proc);
    for f in ["credentials.toml", "zenoh-users.txt"] {
        let mode = std::fs::metadata(dir.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{f} has mode {mode:o}");
    }
    let logins = logins(&dir);
    let stop = hex(&proto::encode(&proto::Control::new(run, proto::ControlCommand::Stop)));
    let weights = dir.join("tampered-weights.bin");
    std::fs::write(&weights, tampered_weights(port, &dir, run)).unwrap();
    let dqn_version = || scrape(&a0, "mindbridge_weights_version", "model=\"dqn\"").unwrap();

    // 1. no login, and a wrong password: the session is refused, and the learner counts it
    for login in [None, Some(("actor-0", "not-the-password"))] {
        let r = rogue(port, run, login, Some(&stop), &weights);
        assert_eq!(r["connected"], false, "{login:?}: {r}");
        println!("refused: login {:?} → {}", login.map(|l| l.0), r["error"]);
    }
    wait_metric(&l.metrics, "mindbridge_zenoh_refusals_total", "kind=\"auth\"", 2.0, STARTUP, &l.proc);

    // 2. an actor's own login: it gets in, but reads no experience or stats, and its tampered
    // weights and its stop reach no actor
    let pid = actor_pid(&dir, 0);
    let r = rogue(port, run, Some(("actor-0", &logins["actor-0"])), Some(&stop), &weights);
    println!("with actor-0's login: {r}");
    assert_eq!(r["connected"], true, "{r}");
    assert_eq!((r["experience"].as_u64(), r["stats"].as_u64()), (Some(0), Some(0)), "{r}");
    let refusals =
        wait_metric(&l.metrics, "mindbridge_zenoh_refusals_total", "kind=\"acl\"", 1.0, STARTUP, &l.proc);
    let steps = scrape(&a0, "mindbridge_env_steps_total", "").unwrap();
    wait_metric(&a0, "mindbridge_env_steps_total", "", steps + 20.0, STARTUP, &l.proc);
    assert!(pid_alive(pid), "actor 0 stopped on a stranger's ctl");
    assert!(dqn_version() < 1000.0, "the tampered weights reached actor 0: version {}", dqn_version());
    let log = l.proc.output();
    assert!(log.contains("Zenoh refused: peer") && log.contains("/weights/dqn"), "{}", tail(&log, 30));
    println!("the learner counted {refusals} denied messages");

    // 3. the control: the learner's login does get what the list withholds from actors, so the
    // zeros above are refusals, not a blind probe
    let r = rogue(port, run, Some(("learner", &logins["learner"])), None, &weights);
    println!("with the learner's login: {r}");
    assert!(r["experience"].as_u64().unwrap() > 0, "{r}");
    wait_metric(&a0, "mindbridge_weights_version", "model=\"dqn\"", 1000.0, Duration::from_secs(20), &l.proc);
    rogue(port, run, Some(("learner", &logins["learner"])), Some(&stop), &weights);
    assert!(wait_for(Duration::from_secs(20), || (!pid_alive(pid)).then_some(())).is_some(), "no stop");
    // a graceful stop also stops the actor the learner restarted
    let mut l = l;
    assert!(
        l.proc.terminate(Duration::from_secs(30)).is_some_and(|s| s.success()),
        "{}",
        tail(&l.proc.output(), 30)
    );
}

fn serial_run(dir: &Path) -> (String, String) {
    let mut args: Vec<String> = vec!["--actors".into(), "2".into(), "--run-dir".into()];
    args.push(dir.display().to_string());
    args.extend(small_run("systest-serial"));
    args.extend(["--set".into(), "learner.max_env_steps=1200".into()]);
    args.extend([
        "--set".into(),
        "learner.eval_every=50".into(),
        "--set".into(),
        "learner.eval_episodes=4".into(),
    ]);
    let out = std::process::Command::new(bin("mbserial")).args(&args).output().unwrap();
    assert!(out.status.success(), "serial run failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let summary = stdout.lines().find(|l| l.starts_with("SUMMARY ")).expect("summary line").to_string();
    let csvs = ["returns.csv", "eval.csv"].map(|f| std::fs::read_to_string(dir.join(f)).unwrap()).join("\n");
    (summary, csvs)
}

#[test]
fn serial_mode_is_deterministic() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (a, b) = (scratch("serial-a"), scratch("serial-b"));
    let (sa, ra) = serial_run(&a);
    let (sb, rb) = serial_run(&b);
    assert_eq!(sa, sb, "two serial runs with one seed differ");
    assert_eq!(ra, rb);
    let s: serde_json::Value = serde_json::from_str(sa.trim_start_matches("SUMMARY ")).unwrap();
    assert!(s["dqn_updates"].as_u64().unwrap() > 0, "{sa}");
    assert!(s["episodes"].as_u64().unwrap() > 0, "{sa}");
    assert!(s["last_eval_mean"].as_f64().is_some(), "{sa}");
    assert!(ra.lines().count() > 1);
    // `learner --serial` points at the new binary instead of running
    let out = std::process::Command::new(bin("learner")).args(["--serial"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("mbserial"));
}

/// The crate graph of docs/ARCHITECTURE.md (its `crate-graph` block): every workspace crate's
/// dependencies on other workspace crates must be listed there, and the packages a crate must
/// never pull in (libtorch, the network) must be absent from its whole dependency tree.
#[test]
fn crate_graph_is_the_documented_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let doc = std::fs::read_to_string(root.join("docs/ARCHITECTURE.md")).unwrap();
    let block = doc
        .split("```text crate-graph\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("docs/ARCHITECTURE.md has a ```text crate-graph block");
    // "crate: dep dep ... [| never: pkg pkg ...]"
    let mut allowed = std::collections::BTreeMap::<String, (Vec<String>, Vec<String>)>::new();
    for line in block.lines().filter(|l| !l.trim().is_empty()) {
        let (krate, rest) = line.split_once(':').expect("crate: deps");
        let (deps, never) = rest.split_once("| never:").unwrap_or((rest, ""));
        let words = |s: &str| s.split_whitespace().map(String::from).collect::<Vec<_>>();
        allowed.insert(krate.trim().to_string(), (words(deps), words(never)));
    }
    // the host's dependencies only: the lock file's other-platform crates need not be fetched
    let rustc = std::process::Command::new("rustc").arg("-vV").output().unwrap();
    let host = String::from_utf8_lossy(&rustc.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_string))
        .expect("rustc -vV names the host");
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--locked", "--filter-platform", &host])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let name_of = |id: &serde_json::Value| -> String {
        meta["packages"].as_array().unwrap().iter().find(|p| &p["id"] == id).unwrap()["name"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let members: Vec<String> = meta["workspace_members"].as_array().unwrap().iter().map(name_of).collect();
    let nodes = meta["resolve"]["nodes"].as_array().unwrap();
    let node = |name: &str| nodes.iter().find(|n| name_of(&n["id"]) == name).unwrap();
    let mut problems = Vec::new();
    for m in &members {
        let Some((deps, never)) = allowed.get(m) else {
            problems.push(format!("{m} is not in the documented graph"));
            continue;
        };
        // direct edges to workspace crates (normal and build dependencies; dev-dependencies are
        // the tests' business)
        for d in node(m)["deps"].as_array().unwrap() {
            let normal = d["dep_kinds"].as_array().unwrap().iter().any(|k| k["kind"] != "dev");
            let dep = name_of(&d["pkg"]);
            if normal && members.contains(&dep) && !deps.contains(&dep) {
                problems.push(format!("{m} → {dep} is not a documented edge"));
            }
        }
        // the whole tree, for what must never be in it
        let mut seen = std::collections::BTreeSet::new();
        let mut stack = vec![m.clone()];
        while let Some(n) = stack.pop() {
            if !seen.insert(n.clone()) {
                continue;
            }
            for d in node(&n)["deps"].as_array().unwrap() {
                if d["dep_kinds"].as_array().unwrap().iter().any(|k| k["kind"] != "dev") {
                    stack.push(name_of(&d["pkg"]));
                }
            }
        }
        for bad in never {
            if seen.contains(bad) {
                problems.push(format!("{m} depends (through its tree) on {bad}, which it must never"));
            }
        }
    }
    assert!(problems.is_empty(), "the crate graph left docs/ARCHITECTURE.md:\n{}", problems.join("\n"));
    assert!(members.contains(&"harness".to_string()) && allowed.contains_key("learner"));
}

/// `mbbench --only peer --quick`: Stable-Baselines3's DQN and our phase 2 (the real learner and
/// two actors) run one after the other, and the JSON lines carry the rows issue 20 names.
#[test]
fn mbbench_peer_rows_are_written() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("peer");
    let json = dir.join("peer.jsonl");
    let out = std::process::Command::new(bin("mbbench"))
        .args(["--only", "peer", "--quick", "--json"])
        .arg(&json)
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .output()
        .unwrap();
    assert!(out.status.success(), "mbbench failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<serde_json::Value> =
        std::fs::read_to_string(&json).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let peer = rows.iter().find(|r| r["part"] == "peer").expect("a peer row");
    assert_eq!(peer["system"], "sb3-dqn");
    for belief in ["none", "sb"] {
        let r = rows
            .iter()
            .find(|r| r["part"] == "system" && r["belief"] == belief)
            .unwrap_or_else(|| panic!("no system row for {belief}: {rows:?}"));
        assert_eq!(r["system"], "mindbridge");
        assert!(r["env_steps"].as_u64().unwrap() >= 4_000, "{r}");
    }
    for r in rows.iter().filter(|r| r["part"] == "peer" || r["part"] == "system") {
        let (steps, updates) = (r["env_steps_per_s"].as_f64().unwrap(), r["updates_per_s"].as_f64().unwrap());
        assert!(steps > 0.0 && updates > 0.0 && updates < steps, "{r}");
    }
    assert_eq!(rows.iter().filter(|r| r["part"] == "ratio").count(), 2);
}
