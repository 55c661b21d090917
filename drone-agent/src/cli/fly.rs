//! `fly`: live flight. Photos come from the folder the camera writes into, attitude and
//! height from the flight controller's telemetry, and every fix goes back to it.

use std::error::Error;
use std::time::Duration;

use clap::Args;

use wildfix_agent::live::{self, LiveConfig};
use wildfix_agent::stop::Stop;
use wildfix_agent::AgentError;

use super::flight::FlightArgs;
use super::mavlink::MavlinkArgs;

/// `fly`; it watches `--dji-folder`.
#[derive(Args)]
pub struct FlyArgs {
    #[command(flatten)]
    flight: FlightArgs,
    #[command(flatten)]
    mavlink: MavlinkArgs,
    /// Send only photos whose EXIF capture time is at most this old (by this computer's
    /// clock); older ones, and photos without a capture time, become "not sent" rows.
    #[arg(long, default_value_t = 2.0)]
    max_photo_age_s: f64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
}

impl FlyArgs {
    /// Waits for the flight controller, then flies until `stop` or `--duration-s`.
    pub fn run(self, stop: &Stop) -> Result<(), Box<dyn Error>> {
        let fc = self.mavlink.open()?.ok_or("fly needs --mavlink")?;
        fc.link.wait_for_heartbeat(Duration::from_secs(10))?;
        let live = self.live()?;
        let what = format!("watching {}", live.folder.display());
        self.flight
            .fly(stop, what, Some(&fc.forward), |config, record| {
                live::fly(&live, config, &fc.link, &fc.forward, record)
            })?;
        Ok(())
    }

    /// The camera's folder and the photo age and duration limits.
    fn live(&self) -> Result<LiveConfig, AgentError> {
        let folder = self.flight.dji_folder.clone().ok_or_else(|| {
            AgentError::Invalid(
                "fly watches the camera's folder: give --dji-folder (replay plays datasets)".into(),
            )
        })?;
        Ok(LiveConfig {
            folder,
            max_photo_age: seconds(self.max_photo_age_s, "--max-photo-age-s")?,
            duration: self
                .duration_s
                .map(|s| seconds(s, "--duration-s"))
                .transpose()?,
        })
    }
}

/// A duration of `s` seconds for the option `name`.
fn seconds(s: f64, name: &str) -> Result<Duration, AgentError> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| AgentError::Invalid(format!("{name} must be > 0 seconds, got {s}")))
}
