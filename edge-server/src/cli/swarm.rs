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

/// How a coordinator or operator console joins the site.
#[derive(Args)]
pub struct SessionArgs {
    /// JSON5 session options (mode, listen, connect, TLS); the options below override it.
    #[arg(long)]
    session: Option<PathBuf>,
    /// Endpoint(s) to connect to, e.g. the site router tls/10.0.0.2:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint(s) to listen on.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh role: peer, client or router.
    #[arg(long)]
    mode: Option<Mode>,
}

impl SessionArgs {
    /// The session options: the `--session` file (or the defaults), the options on top.
    fn options(self) -> Result<ZenohOptions, ServiceError> {
        let mut options = match &self.session {
            Some(path) => config::load_session(path)?,
            None => ZenohOptions::default(),
        };
        if !self.connect.is_empty() {
            options.connect = self.connect;
        }
        if !self.listen.is_empty() {
            options.listen = self.listen;
        }
        options.mode = self.mode.unwrap_or(options.mode);
        Ok(options)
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
