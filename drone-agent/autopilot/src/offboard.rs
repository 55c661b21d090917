//! The offboard control loop: the [`Navigator`]'s actions, each through the [`SafetyRelay`],
//! to the flight controller at the setpoint rate. On the first failed check nothing more is
//! relayed and the vehicle is told to hold or land.

use std::time::{Duration, Instant};

use wildfix_protocol::Metres;

use super::connection::FcLink;
use super::dialect::{
    MavFrame, MavMessage, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use super::modes::{Autopilot, FlightMode, Target};
use super::navigator::{Action, End, NavConfig, Navigator, Phase, Vehicle};
use super::safety::{Profile, SafetyLimits, SafetyRelay};
use super::AutopilotError;
use wildfix_geo::{Ned, Offset};

/// PX4 leaves offboard when setpoints come slower than this.
pub const MIN_SETPOINT_RATE_HZ: f64 = 2.0;

/// What to do when a safety check fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum OnFailure {
    /// Stop and hold position (PX4 AUTO.LOITER, ArduPilot BRAKE).
    #[default]
    Hold,
    /// Land where it is.
    Land,
}

/// How to fly an offboard mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffboardConfig {
    /// The firmware.
    pub autopilot: Autopilot,
    /// The relay's limits.
    pub limits: SafetyLimits,
    /// Fraction in (0, 1] of the relay's step limit that the carrot moves per setpoint.
    pub speed_factor: f64,
    /// Setpoints per second, >= [`MIN_SETPOINT_RATE_HZ`].
    pub setpoint_rate_hz: f64,
    /// Take-off height above the arming point.
    pub takeoff_height: Metres,
    /// Hold or land on a failed check.
    pub on_failure: OnFailure,
    /// Give up (and hold) after this long.
    pub max_duration: Duration,
    /// Wait this long for the autopilot's heartbeat.
    pub heartbeat_patience: Duration,
}

impl OffboardConfig {
    /// Defaults for `autopilot` with the limits of `profile`: speed factor 0.5, 5 Hz (so
    /// indoor: 0.2 m steps, 1 m/s), 1 m take-off, hold on failure.
    pub fn new(autopilot: Autopilot, profile: Profile) -> Self {
        Self {
            autopilot,
            limits: profile.limits(),
            speed_factor: 0.5,
            setpoint_rate_hz: 5.0,
            takeoff_height: Metres(1.0),
            on_failure: OnFailure::Hold,
            max_duration: Duration::from_secs(600),
            heartbeat_patience: Duration::from_secs(10),
        }
    }

    /// The navigator's settings.
    ///
    /// # Errors
    /// [`AutopilotError::Invalid`] for a rate below 2 Hz, a speed factor outside (0, 1] or a
    /// take-off above the altitude limit.
    pub fn nav_config(&self) -> Result<NavConfig, AutopilotError> {
        let invalid = |s: String| Err(AutopilotError::Invalid(s));
        if !(self.setpoint_rate_hz >= MIN_SETPOINT_RATE_HZ && self.setpoint_rate_hz <= 50.0) {
            return invalid(format!(
                "setpoint rate must be in [{MIN_SETPOINT_RATE_HZ}, 50] Hz, got {}",
                self.setpoint_rate_hz
            ));
        }
        if !(self.speed_factor > 0.0 && self.speed_factor <= 1.0) {
            return invalid(format!(
                "speed factor must be in (0, 1], got {}",
                self.speed_factor
            ));
        }
        if !(self.takeoff_height.0 > 0.0 && self.takeoff_height <= self.limits.max_height) {
            return invalid(format!(
                "take-off height must be in (0, {}] m",
                self.limits.max_height.0
            ));
        }
        let step = Metres(self.speed_factor * self.limits.max_step.0);
        Ok(NavConfig {
            autopilot: self.autopilot,
            takeoff_height: self.takeoff_height,
            step,
            acceptance: Metres(0.5 * self.limits.max_step.0),
            max_lead: Metres(2.0 * self.limits.max_step.0),
            prestream: Duration::from_millis(500),
            mode_retry: Duration::from_secs(1),
        })
    }

    fn tick(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.setpoint_rate_hz)
    }
}

/// Flies `mission` once the pilot arms; returns how it ended. Between ticks the loop waits in
/// `sleep_until(next_tick)`, which returns `true` when the flight is to stop early (the
/// agent's SIGINT/SIGTERM): then the vehicle is told to hold (whatever the phase: even a
/// vehicle not yet armed by us may be flying) and [`End::Stopped`] is returned.
///
/// # Errors
/// [`AutopilotError::Safety`] when the relay stopped the flight (after commanding hold/land),
/// [`AutopilotError::NoHeartbeat`]/[`AutopilotError::WrongAutopilot`] before the flight, and
/// [`AutopilotError::Invalid`] for a bad configuration and [`AutopilotError::MissionTimeout`].
pub fn run(
    link: &FcLink,
    mission: Vec<Offset>,
    config: &OffboardConfig,
    mut sleep_until: impl FnMut(Instant) -> bool,
) -> Result<End, AutopilotError> {
    let mut nav = Navigator::new(config.nav_config()?, mission);
    let heartbeat = link.wait_for_heartbeat(config.heartbeat_patience)?;
    if heartbeat.autopilot != config.autopilot.mav_autopilot() {
        return Err(AutopilotError::WrongAutopilot {
            expected: config.autopilot,
            found: format!("{:?}", heartbeat.autopilot),
        });
    }
    tracing::info!("offboard: waiting for the pilot to arm");
    let start = Instant::now();
    let mut relay: Option<SafetyRelay> = None;
    let mut next = start;
    loop {
        let now = start.elapsed();
        if now > config.max_duration {
            command_mode(link, config, FlightMode::Hold);
            return Err(AutopilotError::MissionTimeout(config.max_duration));
        }
        let telemetry = link.telemetry();
        if let (Some(hb), Some(position)) = (telemetry.heartbeat, telemetry.local_position) {
            let vehicle = Vehicle {
                armed: hb.armed,
                mode: config.autopilot.mode_of(hb.custom_mode),
                position,
            };
            let before = nav.phase();
            let actions = nav.step(now, &vehicle);
            if nav.phase() != before {
                tracing::info!("offboard: {before:?} -> {:?}", nav.phase());
            }
            if let Some(origin) = nav.origin() {
                let relay = relay.get_or_insert_with(|| SafetyRelay::new(config.limits, origin));
                if let Err(violation) =
                    relay_actions(link, config.autopilot, relay, &actions, position, start)
                {
                    tracing::error!("safety relay stopped relaying: {violation}");
                    let mode = match config.on_failure {
                        OnFailure::Hold => FlightMode::Hold,
                        OnFailure::Land => FlightMode::Land,
                    };
                    command_mode(link, config, mode);
                    return Err(violation.into());
                }
            }
            if let Phase::Done(end) = nav.phase() {
                return Ok(end);
            }
        }
        next += config.tick();
        if sleep_until(next) {
            tracing::warn!("offboard: stopped by a signal; commanding hold");
            command_mode(link, config, FlightMode::Hold);
            return Ok(End::Stopped);
        }
    }
}

/// The tick's actions through the relay: checked and sent one by one, stopping at the first
/// failed check.
fn relay_actions(
    link: &FcLink,
    autopilot: Autopilot,
    relay: &mut SafetyRelay,
    actions: &[Action],
    vehicle: Ned,
    start: Instant,
) -> Result<(), super::safety::SafetyViolation> {
    relay.observe(vehicle, link.position_age().unwrap_or(Duration::MAX))?;
    let target = link.target();
    for action in actions {
        let msg = match *action {
            Action::Setpoint(p) => {
                relay.setpoint(p)?;
                setpoint_message(p, target, start.elapsed())
            }
            Action::Takeoff(height) => {
                relay.takeoff(height)?;
                // Only ArduPilot has a take-off command; the navigator asks for none on PX4.
                let Some(takeoff) = autopilot.takeoff(height, target) else {
                    continue;
                };
                MavMessage::COMMAND_LONG(takeoff)
            }
            Action::SetMode(mode) => {
                tracing::info!("offboard: asking for {mode:?}");
                MavMessage::COMMAND_LONG(autopilot.set_mode(mode, target))
            }
        };
        if let Err(e) = link.send(&msg) {
            tracing::warn!("{e}");
        }
    }
    Ok(())
}

/// Commands `mode` and waits up to 3 s for the heartbeat to show it, asking once a second.
fn command_mode(link: &FcLink, config: &OffboardConfig, mode: FlightMode) {
    let wanted = config.autopilot.custom_mode(mode);
    for _ in 0..3 {
        let msg = MavMessage::COMMAND_LONG(config.autopilot.set_mode(mode, link.target()));
        if let Err(e) = link.send(&msg) {
            tracing::warn!("{e}");
        }
        let deadline = Instant::now() + Duration::from_secs(1);
        while Instant::now() < deadline {
            if link
                .telemetry()
                .heartbeat
                .is_some_and(|h| h.custom_mode == wanted)
            {
                tracing::info!("offboard: vehicle in {mode:?}");
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    tracing::error!("offboard: vehicle did not confirm {mode:?}");
}

/// `SET_POSITION_TARGET_LOCAL_NED` for a position-only setpoint (velocity, acceleration, yaw
/// and yaw rate ignored).
pub fn setpoint_message(p: Ned, target: Target, since_start: Duration) -> MavMessage {
    type M = PositionTargetTypemask;
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: since_start.as_millis() as u32,
        x: p.north.0 as f32,
        y: p.east.0 as f32,
        z: p.down.0 as f32,
        type_mask: M::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        target_system: target.system,
        target_component: target.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validates_rates_and_heights() {
        let mut c = OffboardConfig::new(Autopilot::Px4, Profile::Indoor);
        let nav = c.nav_config().unwrap();
        assert!((nav.step.0 - 0.2).abs() < 1e-12);
        c.setpoint_rate_hz = 1.5;
        assert!(c.nav_config().is_err());
        c.setpoint_rate_hz = 5.0;
        c.speed_factor = 1.2;
        assert!(c.nav_config().is_err());
        c.speed_factor = 1.0;
        c.takeoff_height = Metres(3.5);
        assert!(c.nav_config().is_err());
    }

    #[test]
    fn setpoints_are_position_only() {
        let t = Target {
            system: 1,
            component: 1,
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) =
            setpoint_message(Ned::new(1.0, 2.0, -3.0), t, Duration::from_millis(1500))
        else {
            unreachable!()
        };
        assert_eq!(m.type_mask.bits(), 0b1101_1111_1000);
        assert_eq!((m.x, m.y, m.z, m.time_boot_ms), (1.0, 2.0, -3.0, 1500));
    }
}
