//! The load test's child processes: this same binary started as `loadtest node <role>`.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, OnceLock};

use wildfix_edge::config::ServiceConfig;
use wildfix_edge::coordinator::{Coordinator, CoordinatorConfig};
use wildfix_edge::service::EdgeServer;
use wildfix_engine::engine::{self, EngineConfig};
use wildfix_net::{LogFormat, Mode, ZenohOptions};
use wildfix_protocol::WorkerId;

use super::BoxError;

/// A child role of the load test.
#[derive(Debug, Clone)]
pub enum Node {
    /// A Zenoh router listening on the endpoint.
    Router {
        /// Where to listen.
        listen: String,
    },
    /// An edge worker on a map cache, a client of the router.
    Worker {
        /// Its id.
        id: WorkerId,
        /// The router.
        connect: String,
        /// Map cache from `build-map`.
        map: PathBuf,
        /// Engine threads.
        threads: usize,
    },
    /// The coordinator, a client of the router.
    Coordinator {
        /// The router.
        connect: String,
    },
}

/// Runs a child role until stdin closes (the parent quits or drops it).
///
/// # Errors
/// When the role cannot start.
pub fn run_node(node: Node) -> Result<(), BoxError> {
    let client = |connect: String| ZenohOptions {
        mode: Mode::Client,
        connect: vec![connect],
        ..ZenohOptions::default()
    };
    // Each role holds its handle until stdin closes.
    let hold: Box<dyn std::any::Any> = match node {
        Node::Router { listen } => Box::new(
            ZenohOptions {
                mode: Mode::Router,
                listen: vec![listen],
                ..ZenohOptions::default()
            }
            .open()?,
        ),
        Node::Worker {
            id,
            connect,
            map,
            threads,
        } => {
            wildfix_engine::onnx::init_runtime()?;
            let localizer = engine::build(&EngineConfig::new(map), |_, _| {})?;
            let config = ServiceConfig {
                zenoh: client(connect),
                worker_id: id,
                workers: threads,
                ..ServiceConfig::default()
            };
            Box::new(EdgeServer::start(&config, Arc::new(localizer))?)
        }
        Node::Coordinator { connect } => Box::new(Coordinator::start(&CoordinatorConfig {
            zenoh: client(connect),
            ..CoordinatorConfig::default()
        })?),
    };
    println!("ready");
    let mut sink = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut sink);
    drop(hold);
    Ok(())
}

/// A child process of this binary; killed when dropped.
pub(super) struct Proc {
    pub(super) name: String,
    args: Vec<String>,
    child: Child,
}

/// The log format the site's processes are started with (the loadtest's own).
static LOG_FORMAT: OnceLock<LogFormat> = OnceLock::new();

/// Starts the site's processes logging in `format` (once; later calls change nothing).
pub fn log_children_as(format: LogFormat) {
    let _ = LOG_FORMAT.set(format);
}

impl Proc {
    pub(super) fn spawn(name: &str, args: Vec<String>) -> Result<Self, BoxError> {
        let format = LOG_FORMAT.get().copied().unwrap_or_default();
        let child = Command::new(std::env::current_exe()?)
            .args(["node", "--log-format", format.as_str()])
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()?;
        Ok(Self {
            name: name.to_owned(),
            args,
            child,
        })
    }

    /// Its process id (a new one after `respawn`).
    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL: no goodbye to anyone, as when a machine or process dies.
    pub(super) fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub(super) fn respawn(&mut self) -> Result<(), BoxError> {
        self.kill();
        *self = Self::spawn(&self.name, self.args.clone())?;
        Ok(())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The site's processes: router, workers and coordinator.
pub(super) struct Site {
    /// The Zenoh router.
    pub(super) router: Proc,
    /// The edge workers, `w0`..
    pub(super) workers: Vec<Proc>,
    /// The swarm coordinator.
    pub(super) coordinator: Proc,
}

impl Site {
    /// Each process's role name and pid.
    pub(super) fn pids(&self) -> impl Iterator<Item = (&str, u32)> {
        std::iter::once(&self.router)
            .chain(&self.workers)
            .chain(std::iter::once(&self.coordinator))
            .map(|p| (p.name.as_str(), p.pid()))
    }
}
