//! The command line: the subcommands, grouped by role, and the dispatch to them.
//!
//! - [`tools`]: map and evaluation tools (`build-map`, `localize`, `simulate`, `demo`).
//! - [`worker`]: the edge worker (`serve`).
//! - [`swarm`]: the swarm coordinator and its operator console (`coordinate`, `fleet`).
//! - [`site`]: the secured site's router (`router`, `site-config`).
//! - [`web`]: the operator's live web map, GeoJSON and metrics (`web`).
//!
//! Shared by several: [`choice`] (engine choices with their help), [`progress`] (terminal
//! progress bars), [`signal`] (readiness to systemd, waiting for Ctrl-C or SIGTERM).

use clap::{Parser, Subcommand};
use wildfix_net::LogFormat;

use wildfix_edge::ServiceError;

mod choice;
mod progress;
mod signal;
mod site;
mod swarm;
mod tools;
mod web;
mod worker;

/// The whole command line.
#[derive(Parser)]
#[command(
    name = "edge-server",
    version,
    about = "GNSS-free position fixes from drone photos and a satellite map"
)]
pub struct Cli {
    /// Log lines as `text` (colour only on a terminal) or `json` (one object per line).
    #[arg(long, global = true, default_value_t)]
    pub log_format: LogFormat,
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// One subcommand and its arguments.
#[derive(Subcommand)]
pub enum Command {
    /// Extract map features once and write the versioned cache file.
    BuildMap(tools::BuildMapArgs),
    /// Localize every photo of a WildNav dataset and write results.csv.
    // Boxed: its many options make it several times larger than the other variants.
    Localize(Box<tools::LocalizeArgs>),
    /// Render simulated drone photos with truth from a map.
    Simulate(tools::SimulateArgs),
    /// Serve fixes to drones over Zenoh until Ctrl-C.
    Serve(worker::ServeArgs),
    /// Edge server and drone agent in one process over loopback, on the bundled sample flight.
    Demo(tools::DemoArgs),
    /// Coordinate the swarm until Ctrl-C: assign drones to workers, share capacity as frame
    /// rates, answer fleet queries.
    Coordinate(swarm::CoordinateArgs),
    /// Print the fleet as the coordinator sees it: drones, their worker, last fix, worker load.
    Fleet(swarm::FleetArgs),
    /// Serve the operator's live web map of the site, its GeoJSON and Prometheus metrics,
    /// until Ctrl-C.
    Web(web::WebArgs),
    /// Run a Zenoh router until Ctrl-C from a zenohd-format JSON5 file (the one `zenohd -c`
    /// takes, e.g. from `site-config`).
    Router(site::RouterArgs),
    /// Write the router configuration of a secured site: mutual TLS and per-drone,
    /// per-worker access control.
    SiteConfig(site::SiteConfigArgs),
}

impl Command {
    /// Runs the subcommand to its end (for the long-running ones: until Ctrl-C).
    pub fn run(self) -> Result<(), ServiceError> {
        match self {
            Self::BuildMap(args) => args.run(),
            Self::Localize(args) => args.run(),
            Self::Simulate(args) => args.run(),
            Self::Serve(args) => args.run(),
            Self::Demo(args) => args.run(),
            Self::Coordinate(args) => args.run(),
            Self::Fleet(args) => args.run(),
            Self::Web(args) => args.run(),
            Self::Router(args) => args.run(),
            Self::SiteConfig(args) => args.run(),
        }
    }
}
