//! The flight controller's options of `replay` and `fly` (`--mavlink` and what goes with it)
//! and the forwarder they open: fixes to the flight controller as GPS_INPUT, and NMEA.

use std::error::Error;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;

use wildfix_autopilot::connection::{FcLink, MavAddress};
use wildfix_autopilot::forward::{ForwardConfig, Forwarder};
use wildfix_autopilot::gate::GateConfig;
use wildfix_autopilot::gps_input::GpsInputConfig;

/// The flight controller to forward fixes to; all but `--mavlink` need it.
#[derive(Args)]
pub struct MavlinkArgs {
    /// Flight controller: udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    mavlink: Option<MavAddress>,
    /// Most GPS_INPUT messages per second.
    #[arg(long, default_value_t = 5.0, requires = "mavlink")]
    mavlink_rate: f64,
    /// Never send a fix older than this (capture to send).
    #[arg(long, default_value_t = 1000, requires = "mavlink")]
    max_fix_age_ms: u64,
    /// GPS_INPUT gps_id (0 = GPS1).
    #[arg(long, default_value_t = 0, requires = "mavlink")]
    gps_id: u8,
    /// GPS_INPUT gps_id of the fixes localized onboard (default: --gps-id).
    #[cfg(feature = "onboard")]
    #[arg(long, requires = "mavlink")]
    onboard_gps_id: Option<u8>,
    /// Also send NMEA GGA/RMC to udpout:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long, requires = "mavlink")]
    nmea: Option<MavAddress>,
}

/// The open flight controller and the forwarder of fixes to it.
pub struct Controller {
    /// The link, for its telemetry.
    pub link: Arc<FcLink>,
    /// Fixes to the flight controller.
    pub forward: Forwarder,
}

impl MavlinkArgs {
    /// Opens the flight controller link and the forwarder to it; `None` without `--mavlink`.
    pub fn open(&self) -> Result<Option<Controller>, Box<dyn Error>> {
        let Some(address) = &self.mavlink else {
            return Ok(None);
        };
        let link = Arc::new(FcLink::open(address)?);
        let config = ForwardConfig {
            gate: GateConfig::new(
                self.mavlink_rate,
                Duration::from_millis(self.max_fix_age_ms),
            )?,
            gps: GpsInputConfig {
                gps_id: self.gps_id,
                #[cfg(feature = "onboard")]
                onboard_gps_id: self.onboard_gps_id,
                ..GpsInputConfig::default()
            },
            nmea: self.nmea.clone(),
        };
        let forward = Forwarder::new(link.clone(), &config)?;
        Ok(Some(Controller { link, forward }))
    }
}
