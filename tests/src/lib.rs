//! Helpers for the multi-process tests: locating the built binaries, free loopback ports, child
//! processes that die with the test, Prometheus scrapes, and bounded waiting.
//!
//! The binaries are the ones `cargo build --bins` put beside this test executable's `deps/`
//! folder (`scripts/test` builds them first).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The built binary `name` (`learner`, `actor`, …).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/..");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run `cargo build --workspace --bins` first (scripts/test does)",
        path.display()
    );
    path
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A fresh scratch directory.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mb-systest-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A child process killed (SIGKILL) when dropped, its output in `log`.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn spawn(program: &Path, args: &[String], log: &Path) -> Proc {
        let f = std::fs::File::create(log).unwrap();
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        Proc { child, log: log.into() }
    }
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
    /// SIGTERM, then wait up to `timeout` for the exit status.
    pub fn terminate(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        signal(self.pid(), libc_sigterm());
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn libc_sigterm() -> i32 {
    15
}

/// Sends signal `sig` to `pid` (through `kill(1)`: the tests need no libc binding).
pub fn signal(pid: u32, sig: i32) {
    let _ = Command::new("kill").arg(format!("-{sig}")).arg(pid.to_string()).status();
}

/// Whether process `pid` exists (and is no zombie).
pub fn pid_alive(pid: u32) -> bool {
    procfs::process::Process::new(pid as i32).and_then(|p| p.stat()).is_ok_and(|s| s.state != 'Z')
}

/// Live `actor` processes whose arguments hold `run_dir`'s config (a run's actors, wherever they
/// came from), by procfs.
pub fn actor_processes(run_dir: &Path) -> Vec<u32> {
    let config = std::fs::canonicalize(run_dir.join("config.toml")).ok();
    let mut out = Vec::new();
    for p in procfs::process::all_processes().into_iter().flatten().flatten() {
        let Ok(exe) = p.exe() else { continue };
        if exe.file_name().is_none_or(|n| n != "actor") {
            continue;
        }
        let (Ok(cmdline), Ok(cwd)) = (p.cmdline(), p.cwd()) else { continue };
        let ours =
            cmdline.iter().any(|arg| config.is_some() && std::fs::canonicalize(cwd.join(arg)).ok() == config);
        if ours {
            out.push(p.pid() as u32);
        }
    }
    out.sort();
    out
}

/// `GET path` on `addr`; the body on 200.
pub fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    head.starts_with("HTTP/1.1 200").then(|| body.to_string())
}

/// Value of the sample `name{labels}` in exposition text (`labels` as written, e.g. `model="dqn"`,
/// empty for none). Histograms: pass `name_count` / `name_sum`.
pub fn metric(text: &str, name: &str, labels: &str) -> Option<f64> {
    let want = if labels.is_empty() { name.to_string() } else { format!("{name}{{{labels}}}") };
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.rsplit_once(' ').filter(|(k, _)| *k == want).and_then(|(_, v)| v.parse().ok()))
}

/// Scrapes `addr` and reads one metric.
pub fn scrape(addr: &str, name: &str, labels: &str) -> Option<f64> {
    metric(&http_get(addr, "/metrics")?, name, labels)
}

/// Polls `f` every 100 ms until it returns Some or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if t0.elapsed() >= timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The address a process wrote to `file` (metrics endpoints), once it exists.
pub fn read_endpoint(file: &Path, timeout: Duration) -> Option<String> {
    wait_for(timeout, || {
        std::fs::read_to_string(file).ok().filter(|s| !s.trim().is_empty()).map(|s| s.trim().into())
    })
}

/// Config overrides that make a run small and quick (tests only; the defaults are for real runs).
pub fn small_run(run_id: &str) -> Vec<String> {
    [
        format!("run_id=\"{run_id}\""),
        "actor.num_envs=4".into(),
        "actor.send_every=4".into(),
        "actor.steps_per_second=20".into(),
        "actor.stats_every_s=1".into(),
        "learner.min_replay=64".into(),
        "learner.batch_size=32".into(),
        "learner.wm_warmup=20".into(),
        "learner.broadcast_every=10".into(),
        "learner.checkpoint_every_s=2".into(),
        "learner.eval_every=0".into(),
        "learner.max_seconds=0".into(),
        "learner.max_env_steps=0".into(),
        "learner.progress_every_s=2".into(),
        "learner.plot_every_s=3".into(),
        "world_model.hidden=64".into(),
        "bridge.hidden=32".into(),
        "dqn.hidden=[64, 64]".into(),
        // phase 1 of the frozen protocol, tiny: the pipeline, not the quality
        "pretrain.tuples=600".into(),
        "pretrain.held_out=200".into(),
        "pretrain.wm_steps=60".into(),
        "pretrain.bridge_steps=20".into(),
    ]
    .into_iter()
    .flat_map(|s| ["--set".to_string(), s])
    .collect()
}

/// The Python of the reference venv (`gridworld::reference::python`, panicking with its advice).
pub fn python() -> PathBuf {
    gridworld::reference::python().unwrap_or_else(|e| panic!("{e}"))
}

/// A script of the repository's `python/` folder.
pub fn python_script(name: &str) -> PathBuf {
    gridworld::reference::scripts_dir().join(name)
}

/// Lowercase hex of `bytes` (for passing an encoded message on a command line).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The real router: `zenohd` 1.10.2 built by `scripts/setup` into the cache (`MINDBRIDGE_ZENOHD`).
pub fn zenohd() -> PathBuf {
    let path = std::env::var("MINDBRIDGE_ZENOHD").map(PathBuf::from).unwrap_or_else(|_| {
        PathBuf::from(std::env::var("HOME").unwrap()).join(".cache/mindbridge/zenohd/bin/zenohd")
    });
    assert!(
        path.exists(),
        "zenohd not found at {}: run scripts/setup (it builds zenohd 1.10.2)",
        path.display()
    );
    path
}

/// The files of a secured cluster made the way `broker-config/README.md` says.
pub struct SecureCluster {
    /// `zenohd -c` this.
    pub router: PathBuf,
    /// `--zenoh-config` of the learner and of the actors.
    pub learner: PathBuf,
    pub actor: PathBuf,
    /// `--credentials` with every login of the run (one host running the learner and its actors).
    pub credentials: PathBuf,
    /// `--credentials` of the learner's host: its login only.
    pub learner_credentials: PathBuf,
    /// Where the secrets are: `actors/actor-<id>.toml` is the `--credentials` of actor `id`'s host.
    pub secrets: PathBuf,
    /// The test CA and certificates (`make-test-ca`).
    pub certs: PathBuf,
}

/// Runs `program args`, panicking with its output unless it succeeds; returns stdout.
pub fn run_ok(program: &Path, args: &[&str]) -> String {
    let out =
        Command::new(program).args(args).output().unwrap_or_else(|e| panic!("{}: {e}", program.display()));
    assert!(
        out.status.success(),
        "{} {args:?} failed:\n{}{}",
        program.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A secured cluster for run `run_id` with its router at `host:port`, as broker-config/README.md
/// makes one: the test CA (`make-test-ca DIR/certs HOST`), the run's logins and access-control list
/// (`learner --make-credentials DIR/secrets --router-template broker-config/router.json5`), and the
/// placeholders ROUTER_HOST, CERTS_DIR and the listen endpoint filled in. `mtls` switches on mutual
/// TLS in the router.
pub fn secure_cluster(dir: &Path, run_id: &str, host: &str, port: u16, mtls: bool) -> SecureCluster {
    let broker = Path::new(env!("CARGO_MANIFEST_DIR")).join("../broker-config");
    let certs = dir.join("certs");
    let secrets = dir.join("secrets");
    run_ok(&broker.join("make-test-ca"), &[certs.to_str().unwrap(), host]);
    let template = broker.join("router.json5");
    let run = format!("run_id={run_id:?}");
    run_ok(
        &bin("learner"),
        &[
            "--make-credentials",
            secrets.to_str().unwrap(),
            "--router-template",
            template.to_str().unwrap(),
            "--set",
            &run,
        ],
    );
    let fill = |text: String| {
        let text = text
            .replace("CERTS_DIR", certs.to_str().unwrap())
            .replace("tls/0.0.0.0:7447", &format!("tls/{host}:{port}"))
            .replace("tls/ROUTER_HOST:7447", &format!("tls/{host}:{port}"));
        if mtls { text.replace("enable_mtls: false", "enable_mtls: true") } else { text }
    };
    let router = secrets.join("router.json5");
    std::fs::write(&router, fill(std::fs::read_to_string(&router).unwrap())).unwrap();
    let client = |name: &str| {
        let out = dir.join(name);
        std::fs::write(&out, fill(std::fs::read_to_string(broker.join(name)).unwrap())).unwrap();
        out
    };
    SecureCluster {
        router,
        learner: client("learner-client.json5"),
        actor: client("actor-client.json5"),
        credentials: secrets.join("credentials.toml"),
        learner_credentials: secrets.join("learner.toml"),
        secrets,
        certs,
    }
}

impl SecureCluster {
    /// `--credentials` of actor `id`'s host: that actor's login only.
    pub fn actor_credentials(&self, id: u32) -> PathBuf {
        self.secrets.join("actors").join(format!("actor-{id}.toml"))
    }
}
