//! The command line: the subcommands and the dispatch to them.
//!
//! - [`replay`]: `replay`, a recorded flight sent to the edge as live frames.
//! - [`fly`]: `fly`, live flight with the flight controller's telemetry.
//! - [`offboard`]: `offboard`, a waypoint mission behind the safety relay.
//!
//! Shared by `replay` and `fly`: [`flight`] (the flight's options and its run: rows printed,
//! written to the results CSV, summed up) and [`mavlink`] (the flight controller's options
//! and the fix forwarder). [`config`] reads `fly --config FILE` into the command line.

use std::error::Error;

use clap::{Parser, Subcommand};
use wildfix_net::LogFormat;

use wildfix_agent::stop::Stop;

pub mod config;
mod flight;
mod fly;
mod mavlink;
mod offboard;
mod replay;

/// The whole command line.
#[derive(Parser)]
#[command(
    name = "drone-agent",
    version,
    about = "Sends drone frames to a wildfix edge server and records the fixes"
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
    /// Replay a recorded flight (WildNav dataset or DJI photo folder) as live frames;
    /// with --mavlink, the fixes also go to a flight controller as GPS_INPUT.
    Replay(replay::ReplayArgs),
    /// Fly live: photos from the source, attitude and height from the flight controller's
    /// telemetry, every fix to the flight controller.
    Fly(fly::FlyArgs),
    /// Fly a local waypoint mission in PX4 offboard / ArduPilot GUIDED behind the safety
    /// relay, once the pilot has armed.
    Offboard(offboard::OffboardArgs),
}

impl Command {
    /// Runs the subcommand to its end, or until SIGINT/SIGTERM ends it cleanly.
    pub fn run(self) -> Result<(), Box<dyn Error>> {
        // Installed first, so a signal during the start-up ends the run cleanly too.
        let stop = Stop::on_signals()?;
        match self {
            Self::Replay(args) => args.run(&stop),
            Self::Fly(args) => args.run(&stop),
            Self::Offboard(args) => args.run(&stop),
        }
    }
}
