//! The embedded default: the learner starts N local `actor` processes itself and restarts any that
//! die, a bounded number of times each. The `actor` binary is looked up beside the learner's own
//! executable (both come out of the same `cargo build`).
//!
//! The actors live and die with their learner: each is started with `PR_SET_PDEATHSIG` = SIGTERM,
//! so a learner killed by any means (`kill -9` included) takes its actors with it, and the same
//! command run again (the README's resume) ends up with exactly its N actors, not N orphans plus N
//! new ones. Before starting, the launcher also stops any actor of this run directory that a
//! previous learner left running (its pid file names it; checked against the executable and the
//! config path), for actors started by a learner without that guarantee.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use rustix::process::{Pid, Signal, kill_process};

/// One supervised actor process.
struct Slot {
    id: u32,
    child: Option<Child>,
    /// When the running child started.
    started: Instant,
    /// Restarts in a row of children that died young ([`HEALTHY`]).
    restarts: u32,
    gave_up: bool,
}

/// The local actors.
pub struct Launcher {
    exe: PathBuf,
    run_dir: PathBuf,
    args: Vec<String>,
    num: usize,
    logs: PathBuf,
    endpoints: PathBuf,
    ledgers: PathBuf,
    /// Actor i serves metrics on 127.0.0.1:(base + i); 0 = any free port.
    pub metrics_port_base: u16,
    slots: Vec<Slot>,
    max_restarts: u32,
    last_check: Instant,
}

/// The folder of the local actors' sequence ledgers (`actor --seq-file`), under the run directory.
pub const LEDGERS: &str = "ledger";

/// Whether `pid` is a live `exe` process started with `config` among its arguments.
fn is_our_actor(pid: u32, exe: &Path, config: &Path) -> bool {
    let Ok(proc) = procfs::process::Process::new(pid as i32) else { return false };
    let same_exe = proc.exe().is_ok_and(|p| {
        // a rebuilt binary shows as "PATH (deleted)"
        let p = p.to_string_lossy().trim_end_matches(" (deleted)").to_string();
        std::fs::canonicalize(exe).is_ok_and(|e| Path::new(&p) == e)
    });
    let (Ok(config), Ok(cwd)) = (std::fs::canonicalize(config), proc.cwd()) else {
        return false;
    };
    // its --config, however the previous learner spelled the path
    same_exe
        && proc.cmdline().is_ok_and(|args| {
            args.iter().any(|arg| std::fs::canonicalize(cwd.join(arg)).is_ok_and(|a| a == config))
        })
}

/// Sends `signal` to process `pid` (gone already: nothing to do).
fn signal(pid: u32, signal: Signal) {
    if let Some(pid) = Pid::from_raw(pid as i32) {
        let _ = kill_process(pid, signal);
    }
}

/// Stops the actors of this run directory that a previous learner left running.
fn stop_leftovers(endpoints: &Path, exe: &Path, config: &Path) {
    let Ok(entries) = std::fs::read_dir(endpoints) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !(name.starts_with("actor-") && name.ends_with(".pid")) {
            continue;
        }
        let Some(pid) = std::fs::read_to_string(entry.path()).ok().and_then(|t| t.trim().parse::<u32>().ok())
        else {
            continue;
        };
        if pid == 0 || !is_our_actor(pid, exe, config) {
            continue;
        }
        tracing::warn!(pid, file = %name, "an actor of a previous learner of this run is still running: stopping it");
        signal(pid, Signal::TERM);
        let t0 = Instant::now();
        while is_our_actor(pid, exe, config) && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        if is_our_actor(pid, exe, config) {
            signal(pid, Signal::KILL);
        }
    }
}

/// An actor that ran this long before it exited was healthy: its restart count starts again, so
/// that only a crash loop reaches `learner.max_actor_restarts`, not a long run's occasional deaths.
const HEALTHY: Duration = Duration::from_secs(60);

/// The `actor` executable beside this one.
pub fn actor_exe() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("locating the learner executable")?;
    let exe = me.with_file_name("actor");
    if !exe.exists() {
        anyhow::bail!("no actor executable at {} (build it: cargo build --bins)", exe.display());
    }
    Ok(exe)
}

impl Launcher {
    /// Starts `num` actors with ids 0..num, each `actor --config CONFIG --id I --num-actors N --connect EP`.
    pub fn start(
        num: usize,
        config: &Path,
        connect: &str,
        run_dir: &Path,
        max_restarts: u32,
        metrics_port_base: u16,
        extra: &[String],
    ) -> anyhow::Result<Launcher> {
        let exe = actor_exe()?;
        let logs = run_dir.join("logs");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        let endpoints = run_dir.join("endpoints");
        std::fs::create_dir_all(&endpoints).with_context(|| format!("creating {}", endpoints.display()))?;
        stop_leftovers(&endpoints, &exe, config);
        let mut args = vec![
            "--config".to_string(),
            config.display().to_string(),
            "--num-actors".into(),
            num.to_string(),
            "--connect".into(),
            connect.into(),
        ];
        args.extend_from_slice(extra);
        let mut l = Launcher {
            exe,
            run_dir: run_dir.to_path_buf(),
            args,
            num,
            logs,
            endpoints,
            ledgers: run_dir.join(LEDGERS),
            metrics_port_base,
            slots: Vec::new(),
            max_restarts,
            last_check: Instant::now(),
        };
        for id in 0..num as u32 {
            let child = l.spawn(id)?;
            l.slots.push(Slot {
                id,
                child: Some(child),
                started: Instant::now(),
                restarts: 0,
                gave_up: false,
            });
        }
        Ok(l)
    }

    fn spawn(&self, id: u32) -> anyhow::Result<Child> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.logs.join(format!("actor-{id}.log")))
            .context("opening the actor log")?;
        let mut command = Command::new(&self.exe);
        command
            .args(&self.args)
            .args(["--id", &id.to_string()])
            .arg("--metrics-file")
            .arg(self.endpoints.join(format!("actor-{id}")))
            .arg("--metrics-addr")
            .arg(match self.metrics_port_base {
                0 => "127.0.0.1:0".to_string(),
                base => format!("127.0.0.1:{}", base as u32 + id),
            })
            .arg("--seq-file")
            .arg(self.ledgers.join(format!("actor-{id}.seq")))
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        // the actor gets SIGTERM when this learner dies, however it dies
        node::shutdown::die_with_parent(&mut command, Signal::TERM);
        let child = command.spawn().with_context(|| format!("starting {}", self.exe.display()))?;
        tracing::info!(actor = id, pid = child.id(), "actor process started");
        let _ = std::fs::write(self.endpoints.join(format!("actor-{id}.pid")), child.id().to_string());
        node::status::append(
            &self.run_dir,
            node::status::Event::ActorStarted { actor: id, actor_pid: child.id() },
        );
        Ok(child)
    }

    /// PIDs of the running actors, by id.
    pub fn pids(&self) -> Vec<(u32, Option<u32>)> {
        self.slots.iter().map(|s| (s.id, s.child.as_ref().map(|c| c.id()))).collect()
    }

    /// Restarts actors that exited (checked at most twice a second). Returns restarts done.
    pub fn supervise(&mut self) -> u32 {
        if self.last_check.elapsed() < Duration::from_millis(500) {
            return 0;
        }
        self.last_check = Instant::now();
        let mut restarted = 0;
        for i in 0..self.slots.len() {
            let status = match self.slots[i].child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => status,
                _ => continue,
            };
            let id = self.slots[i].id;
            self.slots[i].child = None;
            if self.slots[i].started.elapsed() >= HEALTHY {
                self.slots[i].restarts = 0;
            }
            if self.slots[i].restarts >= self.max_restarts {
                if !self.slots[i].gave_up {
                    tracing::error!(actor = id, %status, "actor exited; restart limit reached, giving up on it");
                    self.slots[i].gave_up = true;
                }
                continue;
            }
            self.slots[i].restarts += 1;
            tracing::warn!(actor = id, %status, restart = self.slots[i].restarts, "actor exited; restarting");
            match self.spawn(id) {
                Ok(c) => {
                    self.slots[i].child = Some(c);
                    self.slots[i].started = Instant::now();
                    restarted += 1;
                }
                Err(e) => tracing::error!(actor = id, "restart failed: {e:#}"),
            }
        }
        restarted
    }

    /// SIGTERM to every actor, then SIGKILL after `grace`.
    pub fn stop(&mut self, grace: Duration) {
        for s in &self.slots {
            if let Some(c) = &s.child {
                signal(c.id(), Signal::TERM);
            }
        }
        let t0 = Instant::now();
        for s in &mut self.slots {
            if let Some(c) = s.child.as_mut() {
                loop {
                    match c.try_wait() {
                        Ok(Some(_)) | Err(_) => break,
                        Ok(None) if t0.elapsed() > grace => {
                            let _ = c.kill();
                            let _ = c.wait();
                            break;
                        }
                        Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                    }
                }
            }
        }
        tracing::info!(actors = self.num, "local actors stopped");
    }
}
