//! Multi-drone load test with fault injection:
//! `cargo run --release -p tests --bin loadtest -- --drones N --workers M --rate R --seconds S
//! [--faults kill-worker@10,restart-router@20,kill-coordinator@30,flood@5,rogue@8]
//! [--repeat-faults SECONDS] [--router ENDPOINT] [--wait-for-start]`.
//!
//! Progress goes to stdout; the last line is one JSON object with the figures (see
//! `tests::load::LoadReport`). Exits non-zero if any frame went unanswered.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use tests::load::{self, LoadConfig, Node, ScheduledFault};
use wildfix_protocol::WorkerId;

#[derive(Parser)]
#[command(name = "loadtest", args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    node: Option<NodeCommand>,
    /// Log lines (of this process and the site's) as `text` or `json`.
    #[arg(long, global = true, default_value_t)]
    log_format: wildfix_net::LogFormat,
    /// Simulated drones.
    #[arg(long, default_value_t = 8)]
    drones: usize,
    /// Edge worker processes.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Capture rate of each drone, Hz.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Flight length, seconds.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// Engine threads per worker (default: the cores shared among the workers, at least 1).
    #[arg(long)]
    engine_threads: Option<usize>,
    /// Per-frame answer timeout, milliseconds.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// Faults as FAULT@SECONDS, comma-separated: kill-worker, restart-router,
    /// kill-coordinator, flood, rogue.
    #[arg(long, value_delimiter = ',')]
    faults: Vec<ScheduledFault>,
    /// Inject the --faults schedule again every this many seconds (a soak).
    #[arg(long)]
    repeat_faults: Option<f64>,
    /// Give each worker only a west-to-east slice of the map (region-first assignment).
    #[arg(long)]
    split_map: bool,
    /// Scratch folder (default target/loadtest).
    #[arg(long)]
    work_dir: Option<PathBuf>,
    /// Endpoint of the site's router, so a console (`edge-server web`, `fleet`) can join the
    /// run (default: a free loopback port).
    #[arg(long)]
    router: Option<String>,
    /// Fly only once a line arrives on stdin, e.g. when a console has joined the site.
    #[arg(long)]
    wait_for_start: bool,
}

/// The child roles (started by the load test itself).
#[derive(Subcommand)]
enum NodeCommand {
    #[command(hide = true)]
    Node {
        #[command(subcommand)]
        role: Role,
    },
}

#[derive(Subcommand)]
enum Role {
    Router {
        #[arg(long)]
        listen: String,
    },
    Worker {
        #[arg(long)]
        id: WorkerId,
        #[arg(long)]
        connect: String,
        #[arg(long)]
        map: PathBuf,
        #[arg(long)]
        threads: usize,
    },
    Coordinator {
        #[arg(long)]
        connect: String,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    wildfix_net::init_logging(cli.log_format);
    load::log_children_as(cli.log_format);
    if let Some(NodeCommand::Node { role }) = cli.node {
        let node = match role {
            Role::Router { listen } => Node::Router { listen },
            Role::Worker {
                id,
                connect,
                map,
                threads,
            } => Node::Worker {
                id,
                connect,
                map,
                threads,
            },
            Role::Coordinator { connect } => Node::Coordinator { connect },
        };
        return match load::run_node(node) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("node: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let config = LoadConfig {
        drones: cli.drones,
        workers: cli.workers.max(1),
        rate_hz: cli.rate,
        seconds: cli.seconds,
        engine_threads: cli
            .engine_threads
            .unwrap_or((cores / cli.workers.max(1)).max(1)),
        timeout: Duration::from_millis(cli.timeout_ms),
        faults: cli.faults,
        repeat_faults_s: cli.repeat_faults,
        split_map: cli.split_map,
        work_dir: cli.work_dir.unwrap_or_else(load::default_work_dir),
        router: cli.router,
        wait_for_start: cli.wait_for_start,
    };
    match load::run(&config) {
        Ok(report) => {
            println!("{}", report.to_json());
            if report.unanswered == 0 {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("loadtest: {e}");
            ExitCode::FAILURE
        }
    }
}
