//! `offboard`: a local waypoint mission flown in PX4 offboard / ArduPilot GUIDED behind the
//! safety relay, once the pilot has armed.

use std::error::Error;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use wildfix_agent::stop::Stop;
use wildfix_autopilot::connection::{FcLink, MavAddress};
use wildfix_autopilot::mission;
use wildfix_autopilot::modes::Autopilot;
use wildfix_autopilot::offboard::{self, OffboardConfig, OnFailure};
use wildfix_autopilot::safety::Profile;
use wildfix_protocol::Metres;

/// `offboard`.
#[derive(Args)]
pub struct OffboardArgs {
    /// Flight controller: udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    mavlink: MavAddress,
    /// The flight controller's firmware.
    #[arg(long, value_enum)]
    autopilot: Autopilot,
    /// Waypoints, one per line: north_m,east_m,up_m from the take-off point.
    #[arg(long)]
    mission: PathBuf,
    /// Safety relay limits.
    #[arg(long, value_enum, default_value_t)]
    profile: Profile,
    /// Fraction of the relay's step limit the setpoint moves per tick, in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    speed_factor: f64,
    /// Setpoints per second (PX4 leaves offboard below 2).
    #[arg(long, default_value_t = 5.0)]
    setpoint_rate: f64,
    /// Take-off height above the arming point, metres.
    #[arg(long, default_value_t = 1.0)]
    takeoff_m: f64,
    /// What to command when a safety check fails.
    #[arg(long, value_enum, default_value_t)]
    on_failure: OnFailure,
    /// Hold and give up after this many seconds.
    #[arg(long, default_value_t = 600)]
    max_duration_s: u64,
}

impl OffboardArgs {
    /// Checks the mission and the settings, then flies the mission to its end, or holds
    /// when `stop` is set.
    pub fn run(self, stop: &Stop) -> Result<(), Box<dyn Error>> {
        let waypoints = mission::load(&self.mission)?;
        let config = OffboardConfig {
            speed_factor: self.speed_factor,
            setpoint_rate_hz: self.setpoint_rate,
            takeoff_height: Metres(self.takeoff_m),
            on_failure: self.on_failure,
            max_duration: Duration::from_secs(self.max_duration_s),
            ..OffboardConfig::new(self.autopilot, self.profile)
        };
        config.nav_config()?;
        let fc = FcLink::open(&self.mavlink)?;
        println!(
            "offboard: {} waypoints, {} on {}; waiting for the pilot to arm",
            waypoints.len(),
            self.autopilot,
            self.mavlink
        );
        let end = offboard::run(&fc, waypoints, &config, |tick| stop.sleep_until(tick))?;
        println!("offboard: {end:?}");
        Ok(())
    }
}
