//! `mbbench`: what the distributed system costs, printed as markdown tables (docs/PERFORMANCE.md,
//! "Distributed system"): transport, actor inference, learner updates, memory per process and the
//! main job against its peer. The parts, their rows and their JSON lines are `harness::bench`'s
//! (its module doc says what each measures); this binary parses the flags and runs the parts in
//! order.
//!
//! Usage: `mbbench [--seconds S] [--quick] [--only PART]... [--json PATH] [--insecure-transport]
//! [--empty-replay] [--task NAME] [--peer-steps N] [--peer-pretrained DIR] [--peer-beliefs LIST]`;
//! the `actor`, `learner` and `models` binaries must sit next to this one (`cargo build --release
//! --bins`). The tables go to stdout, progress to stderr; `--json PATH` also writes one JSON object
//! per measurement per line to PATH (`--json -`: the JSON lines to stdout and the tables to stderr).

use std::path::PathBuf;

use clap::Parser;
use harness::bench::{self, Bench, peer::PeerArgs, report::Report};

#[derive(Parser, Debug)]
#[command(about = "mindbridge distributed-system benchmark: transport, actor, learner and memory tables")]
struct Args {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Smoke run: 0.2 s per measurement; checks that every part works, the numbers mean little.
    #[arg(long)]
    quick: bool,
    /// Run only these parts (transport, actor, learner, memory, peer; repeatable; default all).
    #[arg(long, value_parser = ["transport", "actor", "learner", "memory", "peer"])]
    only: Vec<String>,
    /// Peer: env steps of each run (SB3's DQN and our phase 2 per belief).
    #[arg(long, default_value_t = 40_000)]
    peer_steps: u64,
    /// The task preset every part runs on (SPEC §2: pf9-v1, pf9-v2, pf11-v2, pf13-v2).
    #[arg(long, default_value = "pf9-v1")]
    task: String,
    /// Peer: a `models pretrain` output for our phase-2 runs (default: untrained stand-ins, made here).
    #[arg(long, value_name = "DIR")]
    peer_pretrained: Option<PathBuf>,
    /// Peer: our belief conditions, in order.
    #[arg(long, value_delimiter = ',', default_value = "none,sb")]
    peer_beliefs: Vec<proto::Condition>,
    /// Also write one JSON object per measurement per line to PATH (`-`: the JSON lines to
    /// stdout and the tables to stderr).
    #[arg(long, value_name = "PATH")]
    json: Option<PathBuf>,
    /// Transport without logins and access control (`--insecure`'s sessions): what security costs,
    /// against a run without this flag.
    #[arg(long)]
    insecure_transport: bool,
    /// Transport: OURS on a learner whose replay starts empty (as this table measured before
    /// 2026-12-16: the inserts then also pay the first touch of the ring's pages), instead of
    /// a full, cycling one.
    #[arg(long)]
    empty_replay: bool,
}

fn main() -> anyhow::Result<()> {
    models::device::keep_freed_memory();
    let args = Args::parse();
    let bench = Bench::new(&args.task, args.seconds, args.quick)?;
    tch::set_num_threads(1);
    let mut rep = Report::open(args.json.as_deref())?;
    bench::machine_facts(&mut rep, &bench)?;
    let part = |name: &str| args.only.is_empty() || args.only.iter().any(|p| p == name);
    if part("transport") {
        bench::transport::run(&mut rep, &bench, args.insecure_transport, args.empty_replay)?;
    }
    if part("actor") {
        bench::inference::run(&mut rep, &bench)?;
    }
    // the learner-like RSS row of part 4 is this process after part 3
    let learner_rss = if part("learner") { Some(bench::updates::run(&mut rep, &bench)?) } else { None };
    if part("memory") {
        bench::memory::run(&mut rep, &bench, learner_rss)?;
    }
    if part("peer") {
        let peer = PeerArgs {
            steps: args.peer_steps,
            pretrained: args.peer_pretrained,
            conditions: args.peer_beliefs,
        };
        bench::peer::run(&mut rep, &bench, &peer)?;
    }
    bench::end(&mut rep)?;
    rep.finish()
}
