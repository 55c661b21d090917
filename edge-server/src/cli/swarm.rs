//! The swarm: `coordinate` runs the coordinator (who serves which drone, how fast) until
//! Ctrl-C; `fleet` is the operator's console query of the fleet it sees.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use zenoh::Wait;

use wildfix_edge::config;
use wildfix_edge::coordinator::{self, Coordinator, CoordinatorConfig};
use wildfix_edge::ServiceError;
use wildfix_net::{Mode, ZenohOptions};

use super::signal::ready_until_stopped;

/// How a coordinator or operator console joins the site (`web` adds no Zenoh `--listen`:
/// there it is the HTTP address).
#[derive(Args)]
pub struct JoinArgs {
    /// JSON5 session options (mode, listen, connect, TLS); the options below override it.
    #[arg(long)]
    session: Option<PathBuf>,
    /// Endpoint(s) to connect to, e.g. the site router tls/10.0.0.2:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh role: peer, client or router.
    #[arg(long)]
    mode: Option<Mode>,
}

impl JoinArgs {
    /// The session options: the `--session` file (or the defaults), the options on top.
    pub fn options(self, listen: Vec<String>) -> Result<ZenohOptions, ServiceError> {
        let mut options = match &self.session {
            Some(path) => config::load_session(path)?,
            None => ZenohOptions::default(),
        };
        if !self.connect.is_empty() {
            options.connect = self.connect;
        }
        if !listen.is_empty() {
            options.listen = listen;
        }
        options.mode = self.mode.unwrap_or(options.mode);
        Ok(options)
    }
}

/// [`JoinArgs`] and Zenoh endpoints to listen on.
#[derive(Args)]
pub struct SessionArgs {
    #[command(flatten)]
    join: JoinArgs,
    /// Endpoint(s) to listen on.
    #[arg(long)]
    listen: Vec<String>,
}

impl SessionArgs {
    fn options(self) -> Result<ZenohOptions, ServiceError> {
        self.join.options(self.listen)
    }
}

/// `coordinate`.
#[derive(Args)]
pub struct CoordinateArgs {
    #[command(flatten)]
    session: SessionArgs,
}

impl CoordinateArgs {
    /// Runs the coordinator until Ctrl-C.
    pub fn run(self) -> Result<(), ServiceError> {
        let config = CoordinatorConfig {
            zenoh: self.session.options()?,
            ..CoordinatorConfig::default()
        };
        let coordinator = Coordinator::start(&config)?;
        println!("coordinator running; Ctrl-C to stop (drones keep their assignments)");
        ready_until_stopped()?;
        coordinator.shutdown();
        Ok(())
    }
}

/// `fleet`.
#[derive(Args)]
pub struct FleetArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// Give up after this long without an answer, milliseconds.
    #[arg(long, default_value_t = 3000)]
    timeout_ms: u64,
}

impl FleetArgs {
    /// Asks the coordinator for the fleet report and prints it.
    pub fn run(self) -> Result<(), ServiceError> {
        let session = self.session.options()?.open()?;
        let report = coordinator::fetch_fleet(&session, Duration::from_millis(self.timeout_ms));
        if let Err(e) = session.close().wait() {
            tracing::warn!("session not closed cleanly: {e}");
        }
        print!("{}", coordinator::render_fleet(&report?));
        Ok(())
    }
}
