//! Part 4, memory per process: peak RSS of the real `actor` binary (private and shared) under
//! both protocols, and this process as a stand-in for the learner (see the [module doc](super)).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use config::Protocol;
use learner::trainer::Trainers;
use node::net::Join;
use node::security::Security;
use proto::Keys;
use serde_json::json;
use tch::Device;
use zenoh::Wait;

use super::process::Mem;
use super::report::{Report, say};
use super::updates::LearnerRss;
use super::{Bench, MIB, free_port, stand_in_weights};

/// Peak memory of one actor process run to completion.
struct ActorRun {
    peak: Mem,
    samples: u32,
    seconds: f64,
}

/// Runs the real `actor` binary for `steps` unpaced batched steps of 16 environments and samples
/// its memory every 10 ms. Zenoh 1.10 will not open a client session while no endpoint answers
/// (`connect/exit_on_failure` only applies to peers), so a bare peer session of this process
/// listens where the actor connects; with `weights` it also answers the latest-weights query as the
/// learner does, so that the actor runs its `sb` inference instead of acting randomly. Like a
/// learner's rate limiter with room to spare, it sends the actor a Release every 500 ms (an actor
/// starts held until its learner paces it).
fn run_actor(bench: &Bench, exe: &Path, steps: u64, weights: bool) -> anyhow::Result<ActorRun> {
    // without weights the frozen protocol's actor would wait for them without stepping
    let protocol = if weights { Protocol::Frozen } else { Protocol::Joint };
    let cfg = bench.config(protocol);
    let keys = Keys::new(&cfg.run_id).map_err(|e| anyhow!("run id: {e}"))?;
    let port = free_port()?;
    let connect = format!("tcp/127.0.0.1:{port}");
    // a memory measurement: the session is open (the actor is started with --insecure too)
    let stand_in = node::net::open(&Join::Listen(vec![connect.clone()]), &Security::Insecure)?;
    let queryable = if weights {
        let latest: Vec<_> = stand_in_weights(&Trainers::new(&cfg, Device::Cpu)?)?
            .iter()
            .map(|msg| (keys.weights_latest(msg.model), proto::encode(msg)))
            .collect();
        let q = stand_in
            .declare_queryable(keys.weights_latest_all())
            .callback(move |query| {
                for (key, bytes) in &latest {
                    let _ = query.reply(key.clone(), bytes.clone()).wait();
                }
            })
            .wait()
            .map_err(|e| anyhow!("declaring the latest-weights queryable: {e}"))?;
        Some(q)
    } else {
        None
    };
    let base = std::env::temp_dir().join(format!("mbbench-actor-{}-{weights}", std::process::id()));
    let (metrics_file, log_file) = (base.with_extension("addr"), base.with_extension("log"));
    let log = std::fs::File::create(&log_file).with_context(|| format!("creating {}", log_file.display()))?;
    let max_steps = steps.to_string();
    let mut child = Command::new(exe)
        .args(["--connect", connect.as_str(), "--max-steps", max_steps.as_str(), "--insecure"])
        .args(["--set", "actor.steps_per_second=0", "--set", "actor.num_envs=16"])
        .args((protocol == Protocol::Joint).then_some("--joint"))
        .arg("--metrics-file")
        .arg(&metrics_file)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id();
    let (mut peak, mut samples) = (Mem::default(), 0u32);
    let t0 = Instant::now();
    let release = proto::encode(&proto::Control::new(&cfg.run_id, proto::ControlCommand::Release));
    let mut released = None::<Instant>;
    let status = loop {
        if released.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            let _ = stand_in.put(keys.ctl(proto::CtlTarget::All), release.clone()).wait();
            released = Some(Instant::now());
        }
        if let Some(m) = Mem::of(pid) {
            peak = peak.max(m);
            samples += 1;
        }
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            let _ = child.wait();
            bail!("the actor did not finish {steps} steps within 120 s; its log is {}", log_file.display());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let seconds = t0.elapsed().as_secs_f64();
    drop(queryable);
    let _ = stand_in.close().wait();
    let _ = std::fs::remove_file(&metrics_file);
    let err = std::fs::read_to_string(&log_file).unwrap_or_default();
    let _ = std::fs::remove_file(&log_file);
    if !status.success() {
        bail!("the actor exited with {status}; its log:\n{err}");
    }
    if weights && (err.contains("not applied") || err.contains("refused")) {
        bail!("the actor did not take the stand-in's weights; its log:\n{err}");
    }
    Ok(ActorRun { peak, samples, seconds })
}

/// Part 4: the real `actor` binary beside this one, run twice (`--joint` without weights, and the
/// frozen protocol with a stand-in's weights; 20 steps instead of 300 with `--quick`), and this
/// process as the learner-like row when part 3 ran (`learner_rss`).
pub fn run(rep: &mut Report, bench: &Bench, learner_rss: Option<LearnerRss>) -> anyhow::Result<()> {
    let quick = bench.quick;
    let exe = std::env::current_exe().context("locating the mbbench executable")?.with_file_name("actor");
    if !exe.is_file() {
        bail!(
            "the actor binary is missing at {}: build it beside mbbench (cargo build --release -p harness \
            -p actor --bins)",
            exe.display()
        );
    }
    let mut rows = Vec::new();
    for (weights, steps) in [(false, 300), (true, if quick { 20 } else { 300 })] {
        eprintln!("[mbbench] 4. memory: {} ({steps} steps, weights: {weights})", exe.display());
        rows.push((weights, steps, run_actor(bench, &exe, steps, weights)?));
    }
    let me = Mem::of_self().context("reading /proc/self/status")?;
    let mib = |x: u64| x as f64 / MIB;
    say!(rep, "## 4. Memory per process (RSS)\n");
    say!(
        rep,
        "| process | RSS (MiB) | peak RSS, VmHWM (MiB) | private, RssAnon (MiB) | shared files, RssFile \
        (MiB) | how |"
    );
    say!(rep, "|---|---:|---:|---:|---:|---|");
    for (weights, steps, r) in rows {
        let what = if weights {
            "frozen protocol, weights from a stand-in queryable: `sb` inference every step"
        } else {
            "`--joint`, no learner: random actions, models built"
        };
        say!(
            rep,
            "| actor (`actor --max-steps {steps}`, 16 envs, unpaced; {what}) | {:.1} | {:.1} | {:.1} | {:.1} | \
            largest of {} samples of /proc/<pid>/status over its {:.1} s |",
            mib(r.peak.rss),
            mib(r.peak.hwm),
            mib(r.peak.anon),
            mib(r.peak.file),
            r.samples,
            r.seconds
        );
        rep.record(json!({
            "part": "memory", "process": "actor", "protocol": if weights { "frozen" } else { "joint" },
            "weights": weights, "steps": steps, "rss_mib": mib(r.peak.rss), "hwm_mib": mib(r.peak.hwm),
            "anon_mib": mib(r.peak.anon), "file_mib": mib(r.peak.file), "samples": r.samples,
            "seconds": r.seconds,
        }))?;
    }
    if let Some(l) = learner_rss {
        say!(
            rep,
            "| learner-like (this process at the end of part 3: frozen-protocol trainers, replay capacity {} \
            tuples with beliefs, {} filled; plus parts 1–2) | {:.1} | {:.1} | {:.1} | {:.1} | \
            /proc/self/status (RSS at the end of part 3; the rest now) |",
            l.capacity,
            l.filled,
            mib(l.rss),
            mib(me.hwm),
            mib(me.anon),
            mib(me.file)
        );
        rep.record(json!({
            "part": "memory", "process": "learner_like", "protocol": "frozen",
            "replay_capacity": l.capacity, "replay_filled": l.filled, "rss_mib": mib(l.rss),
            "hwm_mib": mib(me.hwm), "anon_mib": mib(me.anon), "file_mib": mib(me.file),
        }))?;
    }
    say!(rep);
    Ok(())
}
