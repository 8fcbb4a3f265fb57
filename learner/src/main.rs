//! `learner`: the training process. `learner --actors 4` is the whole system on one machine:
//! embedded Zenoh on loopback, four local actor processes, a run directory under `runs/`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use config::RunConfig;
use learner::run::{LearnerOptions, run};
use node::net::Join;

#[derive(Parser, Debug)]
#[command(about = "mindbridge learner: trains world model, bridge and DQN from actors' experience")]
struct Args {
    #[command(flatten)]
    run: config::cli::ConfigArgs,
    /// Run directory (default runs/<run_id>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Local actor processes to start and supervise (embedded default).
    #[arg(long, default_value_t = 0)]
    actors: usize,
    /// Moved: serial mode is the `mbserial` binary (harness crate), which takes the same flags.
    #[arg(long, hide = true)]
    serial: bool,
    /// Start from scratch even if the run directory has checkpoints.
    #[arg(long)]
    fresh: bool,
    /// Endpoint to listen on (embedded; default net.listen = tcp/127.0.0.1:7447).
    #[arg(long)]
    listen: Option<String>,
    /// A Zenoh JSON5 config instead of the embedded peer (cluster: broker-config/learner-client.json5).
    #[arg(long)]
    zenoh_config: Option<String>,
    /// Prometheus endpoint address; port 0 picks a free port (printed).
    #[arg(long, default_value = "127.0.0.1:0")]
    metrics_addr: String,
    /// Local actor i serves its metrics on 127.0.0.1:(BASE + i) (0 = any free port; all addresses
    /// are written to RUN/endpoints/).
    #[arg(long, default_value_t = 0)]
    actor_metrics_port_base: u16,
    /// Log JSON lines instead of text (local actors too).
    #[arg(long)]
    log_json: bool,
    /// Print the effective config as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Instead of training: publish a control command (stop, pause, resume) to the run's actors
    /// through --connect (or --zenoh-config), then exit.
    #[arg(long, value_name = "COMMAND")]
    send_ctl: Option<proto::ControlCommand>,
    /// Target of --send-ctl: `all` or an actor id.
    #[arg(long, default_value = "all")]
    ctl_target: String,
    /// Endpoint for --send-ctl, e.g. tcp/127.0.0.1:7447 (default: net.listen).
    #[arg(long)]
    connect: Option<String>,
    /// The run's logins (SPEC §6) for a cluster learner (--zenoh-config) and --send-ctl; the
    /// embedded learner makes RUN_DIR/credentials.toml itself.
    #[arg(long, value_name = "FILE")]
    credentials: Option<PathBuf>,
    /// No logins and no access control: anyone who reaches the endpoint may read experience, push
    /// weights and stop actors. Never the default.
    #[arg(long)]
    insecure: bool,
    /// Instead of training: write a cluster's logins for run_id and net.max_actors actor ids into DIR
    /// (credentials.toml with all, learner.toml, actors/actor-<id>.toml (one each), the router's
    /// zenoh-users.txt; with --router-template also router.json5 with the access-control list), then exit.
    #[arg(long, value_name = "DIR")]
    make_credentials: Option<PathBuf>,
    /// Instead of training: load every checkpoint of the run directory (weights and counters, as a
    /// resume would), print one line each, and exit non-zero if any does not load.
    #[arg(long)]
    check_checkpoints: bool,
    /// The zenohd config --make-credentials completes (broker-config/router.json5).
    #[arg(long, value_name = "FILE", requires = "make_credentials")]
    router_template: Option<PathBuf>,
}

/// Publishes one control message and exits.
fn send_ctl(cfg: &RunConfig, args: &Args, command: proto::ControlCommand) -> anyhow::Result<()> {
    use zenoh::Wait;
    let join = match (&args.zenoh_config, &args.connect) {
        (Some(path), _) => Join::File(path.clone()),
        (None, Some(ep)) => Join::Connect(vec![ep.clone()]),
        (None, None) => Join::Connect(vec![cfg.net.listen.clone()]),
    };
    let target = proto::CtlTarget::parse(&args.ctl_target)
        .ok_or_else(|| anyhow::anyhow!("--ctl-target {:?}: use `all` or an actor id", args.ctl_target))?;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| PathBuf::from("runs").join(&cfg.run_id));
    let credentials = args.credentials.clone().or_else(|| node::security::credentials_in(&run_dir));
    let security = node::security::client(
        args.insecure,
        credentials.as_deref(),
        &cfg.run_id,
        node::security::Role::Learner,
        join.is_file(),
    )?;
    let session = node::net::open(&join, &security)?;
    let keys = proto::Keys::new(&cfg.run_id).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
    // give the session a moment to learn the actors' subscriptions
    std::thread::sleep(std::time::Duration::from_millis(500));
    let msg = proto::Control::new(&cfg.run_id, command);
    session
        .put(keys.ctl(target), proto::encode(&msg))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing the control message: {e}"))?;
    let _ = session.close().wait();
    println!("sent {command:?} to {} of run {}", args.ctl_target, cfg.run_id);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    models::device::keep_freed_memory();
    let args = Args::parse();
    node::logging::init(args.log_json);
    let listen: Vec<String> = args.listen.iter().map(|l| format!("net.listen={l:?}")).collect();
    let cfg = args.run.load(&listen).context("loading the run config")?;
    if args.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    if let Some(command) = args.send_ctl {
        return send_ctl(&cfg, &args, command);
    }
    if let Some(dir) = &args.make_credentials {
        let files = node::security::make_cluster(
            dir,
            &cfg.run_id,
            cfg.net.max_actors,
            args.router_template.as_deref(),
        )?;
        println!("logins of run {:?} for the learner and actor ids 0..{}:", cfg.run_id, cfg.net.max_actors);
        for f in files {
            println!("  {}", f.display());
        }
        println!(
            "keep them private (mode 0600) and give each host only its own with --credentials: the learner \
             {}, actor <id> {}/actor-<id>.toml, the router {} and router.json5; \
             {} holds every login (one host running the learner and its actors)",
            node::security::LEARNER_FILE,
            node::security::ACTORS_DIR,
            node::security::DICTIONARY_FILE,
            node::security::CREDENTIALS_FILE
        );
        return Ok(());
    }
    let run_dir = args.run_dir.clone().unwrap_or_else(|| PathBuf::from("runs").join(&cfg.run_id));
    if args.check_checkpoints {
        return learner::checkpoint::check_all(&cfg, &run_dir);
    }
    if args.serial {
        anyhow::bail!(
            "serial mode is the `mbserial` binary now (same flags, without --serial): \
             mbserial --actors {} --run-dir {}",
            args.actors.max(1),
            run_dir.display()
        );
    }
    let join = match &args.zenoh_config {
        Some(path) => Join::File(path.clone()),
        None => Join::Listen(vec![cfg.net.listen.clone()]),
    };
    let mut actor_args = Vec::new();
    if args.log_json {
        actor_args.push("--log-json".to_string());
    }
    if let Some(path) = &args.zenoh_config {
        // cluster: local actors join through the same router, with the actor-side config
        let actor_cfg = path.replace("learner-client", "actor-client");
        actor_args.extend(["--zenoh-config".to_string(), actor_cfg]);
    }
    run(
        cfg,
        LearnerOptions {
            run_dir,
            actors: args.actors,
            join,
            metrics_addr: args.metrics_addr,
            fresh: args.fresh,
            actor_args,
            actor_metrics_port_base: args.actor_metrics_port_base,
            insecure: args.insecure,
            credentials: args.credentials.clone(),
        },
    )
}
