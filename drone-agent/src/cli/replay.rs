//! `replay`: a recorded flight (WildNav dataset or DJI photo folder) sent to the edge as
//! live frames; with `--mavlink`, every fix also goes to the flight controller.

use std::error::Error;

use clap::Args;

use wildfix_agent::live::forward_fix;
use wildfix_agent::replay;
use wildfix_agent::stop::Stop;

use super::flight::FlightArgs;
use super::mavlink::MavlinkArgs;

/// `replay`.
#[derive(Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    flight: FlightArgs,
    #[command(flatten)]
    mavlink: MavlinkArgs,
}

impl ReplayArgs {
    /// Replays every photo, or those before `stop`, and writes the results CSV.
    pub fn run(self, stop: &Stop) -> Result<(), Box<dyn Error>> {
        let fc = self.mavlink.open()?;
        let forward = fc.as_ref().map(|fc| &fc.forward);
        let photos = self.flight.recorded()?;
        let what = format!("{} frames", photos.len());
        self.flight.fly(stop, what, forward, |config, record| {
            replay::replay(photos, config, |row| {
                if let Some(forward) = forward {
                    forward_fix(forward, row);
                }
                record(row);
            })
        })?;
        Ok(())
    }
}
