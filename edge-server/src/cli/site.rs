//! The secured site: `router` runs its Zenoh router until Ctrl-C; `site-config` writes that
//! router's configuration (mutual TLS, per-drone and per-worker access control).

use std::path::PathBuf;

use clap::Args;
use zenoh::Wait;

use wildfix_edge::site::{self, Roster, SiteConfig};
use wildfix_edge::ServiceError;
use wildfix_protocol::{DroneId, WorkerId};

use super::signal::ready_until_stopped;

/// `router`.
#[derive(Args)]
pub struct RouterArgs {
    /// Router configuration file.
    #[arg(long)]
    config: PathBuf,
}

impl RouterArgs {
    /// Runs the router until Ctrl-C, then closes it.
    pub fn run(self) -> Result<(), ServiceError> {
        let router = site::run_router(site::load_router_config(&self.config)?)?;
        println!(
            "router {} running {}; Ctrl-C to stop",
            router.zid(),
            self.config.display()
        );
        ready_until_stopped()?;
        router.close().wait().map_err(|source| ServiceError::Zenoh {
            what: "cannot close the router",
            source,
        })
    }
}

/// `site-config`.
#[derive(Args)]
pub struct SiteConfigArgs {
    /// Drone ids (certificate common names), comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    drones: Vec<DroneId>,
    /// Edge worker ids, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    workers: Vec<WorkerId>,
    /// Coordinator name(s).
    #[arg(long, value_delimiter = ',')]
    coordinator: Vec<String>,
    /// Operator console names.
    #[arg(long, value_delimiter = ',')]
    operators: Vec<String>,
    /// Folder of ca.crt, router.crt and router.key on the router's host.
    #[arg(long)]
    pki: PathBuf,
    /// TLS endpoint(s) to listen on.
    #[arg(long, default_value = "tls/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Host names/IPs clients reach the router by (router.crt's SANs, make-test-pki.sh's
    /// ROUTER_HOSTS), comma-separated: no client may be named after one.
    #[arg(long, value_delimiter = ',', default_value = site::DEFAULT_ROUTER_HOST)]
    router_hosts: Vec<String>,
    /// Configuration file to write.
    #[arg(long)]
    out: PathBuf,
}

impl SiteConfigArgs {
    /// Writes the router configuration of the site's roster.
    pub fn run(self) -> Result<(), ServiceError> {
        let roster = Roster {
            drones: self.drones,
            workers: self.workers,
            coordinators: self.coordinator,
            operators: self.operators,
        };
        let site = SiteConfig {
            router_hosts: self.router_hosts,
            ..SiteConfig::new(roster, self.listen, &self.pki)
        };
        let text = site.to_json5()?;
        std::fs::write(&self.out, text)
            .map_err(|e| ServiceError::Config(format!("{}: {e}", self.out.display())))?;
        println!("wrote {}", self.out.display());
        Ok(())
    }
}
