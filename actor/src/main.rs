//! `actor`: one actor process. Usually started by `learner --actors N`; start more by hand with
//! `actor --connect tcp/HOST:PORT --config RUN_DIR/config.toml --id I` to join a running run.

use std::path::PathBuf;

use actor::run::{ActorOptions, run};
use anyhow::Context;
use clap::Parser;
use node::net::Join;

#[derive(Parser, Debug)]
#[command(about = "mindbridge actor: steps environments, acts on the learner's weights, sends experience")]
struct Args {
    /// The run's config (the learner writes RUN_DIR/config.toml), overrides, belief condition.
    #[command(flatten)]
    run: config::cli::ConfigArgs,
    /// This actor's id (its environments are seeded seed + id).
    #[arg(long, default_value_t = 0)]
    id: u32,
    /// Actors in the run, for the Ape-X exploration schedule.
    #[arg(long, default_value_t = 1)]
    num_actors: usize,
    /// Endpoint of the learner (embedded run) or router, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// A Zenoh JSON5 config instead of --connect (cluster: broker-config/actor-client.json5).
    #[arg(long)]
    zenoh_config: Option<String>,
    /// The run's credentials file (SPEC §6): this actor logs in as `actor-<id>`. Default: the
    /// credentials.toml beside --config (the learner writes RUN_DIR/credentials.toml), if there is one.
    /// In a cluster: actors/actor-<id>.toml from `learner --make-credentials`, this actor's login
    /// only (a file with other actors' logins and not the learner's is refused).
    #[arg(long, value_name = "FILE")]
    credentials: Option<PathBuf>,
    /// Join without a login: only for a learner or router that runs open (--insecure there too).
    #[arg(long)]
    insecure: bool,
    /// Prometheus endpoint address; port 0 picks a free port (logged).
    #[arg(long, default_value = "127.0.0.1:0")]
    metrics_addr: String,
    /// Write the bound metrics address to this file.
    #[arg(long)]
    metrics_file: Option<PathBuf>,
    /// Stop after this many batched steps (0 = until stopped).
    #[arg(long, default_value_t = 0)]
    max_steps: u64,
    /// The sequence ledger (actor/src/ledger.rs): the last experience batch's sequence number, kept
    /// so that this actor restarted continues its sequence and the learner counts the batches in
    /// flight at a crash as lost. `learner --actors N` gives its actors RUN_DIR/ledger/actor-<id>.seq.
    #[arg(long, value_name = "FILE")]
    seq_file: Option<PathBuf>,
    /// Log JSON lines instead of text.
    #[arg(long)]
    log_json: bool,
}

fn main() -> anyhow::Result<()> {
    models::device::keep_freed_memory();
    let args = Args::parse();
    node::logging::init(args.log_json);
    let cfg = args.run.load(&[]).context("loading the run config")?;
    let join = match (&args.zenoh_config, args.connect.is_empty()) {
        (Some(path), _) => Join::File(path.clone()),
        (None, false) => Join::Connect(args.connect.clone()),
        (None, true) => Join::Connect(vec![cfg.net.listen.clone()]),
    };
    let beside_config =
        args.run.config.as_ref().and_then(|c| c.parent()).and_then(node::security::credentials_in);
    let credentials = args.credentials.clone().or(beside_config);
    let security = node::security::client(
        args.insecure,
        credentials.as_deref(),
        &cfg.run_id,
        node::security::Role::Actor(args.id),
        join.is_file(),
    )
    .with_context(|| format!("actor {}", args.id))?;
    let opts = ActorOptions {
        id: args.id,
        num_actors: args.num_actors,
        join,
        security,
        metrics_addr: args.metrics_addr,
        max_steps: args.max_steps,
        metrics_file: args.metrics_file,
        seq_file: args.seq_file,
    };
    run(cfg, opts)
}
