//! The edge worker: `serve` answers drones' frames over Zenoh until Ctrl-C.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;

use wildfix_edge::config::ServiceConfig;
use wildfix_edge::service::EdgeServer;
use wildfix_edge::ServiceError;
use wildfix_engine::engine::EngineConfig;
use wildfix_net::Mode;
use wildfix_protocol::WorkerId;

use super::progress;
use super::signal::ready_until_stopped;
use super::tools::TerrainArgs;

/// `serve`.
#[derive(Args)]
pub struct ServeArgs {
    /// WildNav `map.csv` or a cache from `build-map`.
    #[arg(long)]
    map: PathBuf,
    /// JSON5 service config; the options below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Endpoint(s) to listen on, e.g. tcp/0.0.0.0:7447.
    #[arg(long)]
    listen: Vec<String>,
    /// Endpoint(s) to connect to (a router, or other peers).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh role: peer, client or router.
    #[arg(long)]
    mode: Option<Mode>,
    /// This worker's id.
    #[arg(long)]
    worker_id: Option<WorkerId>,
    /// Engine threads (0 = one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Frames captured longer ago than this are dropped as stale, milliseconds.
    #[arg(long)]
    stale_after_ms: Option<u64>,
    /// Frames waiting for a worker at most.
    #[arg(long)]
    queue_bound: Option<usize>,
    /// The ground under every drone's frames (one altitude reference and take-off for all).
    #[command(flatten)]
    terrain: TerrainArgs,
}

impl ServeArgs {
    /// The service's settings: the `--config` file (or the defaults), the options on top.
    fn service_config(&self) -> Result<ServiceConfig, ServiceError> {
        let mut config = match &self.config {
            Some(path) => ServiceConfig::load(path)?,
            None => ServiceConfig::default(),
        };
        if !self.listen.is_empty() {
            config.zenoh.listen.clone_from(&self.listen);
        }
        if !self.connect.is_empty() {
            config.zenoh.connect.clone_from(&self.connect);
        }
        config.zenoh.mode = self.mode.unwrap_or(config.zenoh.mode);
        config.worker_id = self.worker_id.clone().unwrap_or(config.worker_id);
        config.workers = self.workers.unwrap_or(config.workers);
        config.stale_after_ms = self.stale_after_ms.unwrap_or(config.stale_after_ms);
        config.queue_bound = self.queue_bound.unwrap_or(config.queue_bound);
        Ok(config)
    }

    /// Builds the engine, serves until Ctrl-C, then answers the frames in flight and stops.
    pub fn run(self) -> Result<(), ServiceError> {
        let config = self.service_config()?;
        let localizer = progress::localizer(&EngineConfig {
            terrain: self.terrain.config()?,
            ..EngineConfig::new(&self.map)
        })?;
        let server = EdgeServer::start(&config, Arc::new(localizer))?;
        println!(
            "edge {} serving wildfix/uav/*/frame on {} ({} engine threads); Ctrl-C to stop",
            config.worker_id,
            config.zenoh.listen.join(", "),
            config.worker_threads()
        );
        ready_until_stopped()?;
        println!("stopping: answering the frames in flight");
        server.shutdown();
        Ok(())
    }
}
