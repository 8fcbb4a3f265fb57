//! `zenohd-metrics`: the cluster's Zenoh router with mindbridge's refusal counter on `/metrics`.
//!
//! ```text
//! zenohd-metrics [--metrics-addr 0.0.0.0:9463] -- zenohd -c router.json5
//! ```
//!
//! `zenohd` enforces a cluster's logins and access-control list but exports no count of what it
//! refuses (DECISIONS 109). This runs it as a child with `RUST_LOG` extended by the two refusal
//! targets and `NO_COLOR` set, passes its log on (its stdout to ours, its stderr to ours) but for the
//! lines switched on only to be counted, counts the refusals in
//! `mindbridge_zenoh_refusals_total{kind="auth"|"acl"}` (`node::security::ZenohdLog`) and serves
//! them with `mindbridge_build_info{role="router"}` as every mindbridge process does. SIGTERM and
//! SIGINT are passed to the router; this exits with the router's status. If this process dies, the
//! router gets SIGKILL (`PR_SET_PDEATHSIG`): a router is never left running without its counter.

use std::io::Write;
use std::os::unix::process::ExitStatusExt as _;
use std::process::Stdio;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use clap::Parser;
use rustix::process::{Pid, Signal, kill_process};
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::signal::unix::{SignalKind, signal};

use node::security::{ZenohdLog, child_filter};

/// The target of this process's own lines (the default filter's `zenoh=warn` would also match
/// `zenohd_metrics`, the crate's own).
const LOG: &str = "mindbridge::router";

/// Runs the Zenoh router and counts what it refuses (mindbridge_zenoh_refusals_total on /metrics).
#[derive(Parser)]
#[command(version)]
struct Args {
    /// Prometheus endpoint address.
    #[arg(long, default_value = "0.0.0.0:9463")]
    metrics_addr: String,
    /// Log this process's own lines as JSON (the router's are passed on as it writes them).
    #[arg(long)]
    log_json: bool,
    /// The router and its arguments, after `--`: `zenohd -c router.json5`.
    #[arg(last = true, required = true, value_name = "ZENOHD")]
    router: Vec<String>,
}

/// Passes `from`'s lines to `to` but for those `log` consumes, until the end of the stream.
async fn follow(from: impl AsyncRead + Unpin, log: Arc<Mutex<ZenohdLog>>, mut to: impl Write) {
    let mut reader = BufReader::new(from);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        match reader.read_until(b'\n', &mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
        let line = String::from_utf8_lossy(&buf);
        let pass = log.lock().unwrap_or_else(|e| e.into_inner()).line(line.trim_end_matches(['\n', '\r']));
        if pass {
            let _ = to.write_all(&buf).and_then(|_| to.flush());
        }
    }
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    node::logging::init(args.log_json);
    let bound = node::metrics::serve(&args.metrics_addr, node::metrics::MetricSet::new("router")).await?;
    let filter = child_filter(std::env::var("RUST_LOG").ok().as_deref());
    tracing::info!(target: LOG, %bound, router = ?args.router, rust_log = %filter, "counting the router's refusals on /metrics");

    let mut command = std::process::Command::new(&args.router[0]);
    command
        .args(&args.router[1..])
        .env("RUST_LOG", &filter)
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // the current-thread runtime spawns from the main thread, which lives as long as this process
    node::shutdown::die_with_parent(&mut command, Signal::KILL);
    let mut command = tokio::process::Command::from(command);
    let mut child = command
        .spawn()
        .with_context(|| format!("starting the router {:?} (is zenohd on PATH?)", args.router[0]))?;
    let pid = child.id().and_then(|id| Pid::from_raw(id as i32)).context("the router's pid")?;
    let log = Arc::new(Mutex::new(ZenohdLog::default()));
    let out = tokio::spawn(follow(child.stdout.take().expect("piped"), log.clone(), std::io::stdout()));
    let err = tokio::spawn(follow(child.stderr.take().expect("piped"), log, std::io::stderr()));

    let (mut term, mut int) = (signal(SignalKind::terminate())?, signal(SignalKind::interrupt())?);
    let status = loop {
        let sig = tokio::select! {
            status = child.wait() => break status.context("waiting for the router")?,
            _ = term.recv() => Signal::TERM,
            _ = int.recv() => Signal::INT,
        };
        tracing::info!(target: LOG, ?sig, "passing the signal to the router");
        let _ = kill_process(pid, sig);
    };
    let _ = tokio::join!(out, err);
    tracing::info!(target: LOG, %status, "the router exited");
    std::process::exit(status.code().unwrap_or_else(|| 128 + status.signal().unwrap_or(0)));
}
