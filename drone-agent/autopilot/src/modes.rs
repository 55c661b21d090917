//! Per-autopilot flight modes and the MAVLink commands that select them. PX4 and ArduPilot
//! disagree on mode numbers and on how a copter takes off under external control, so every
//! difference is spelled out here, once.

use std::fmt;

use wildfix_protocol::Metres;

use super::dialect::{
    MavAutopilot, MavCmd, MavModeFlag, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA,
};

/// The flight-controller firmware.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Autopilot {
    /// PX4: offboard mode, setpoints must stream at >= 2 Hz.
    Px4,
    /// ArduPilot (ArduCopter): GUIDED mode, take-off by `MAV_CMD_NAV_TAKEOFF`.
    #[value(name = "ardupilot")]
    ArduPilot,
}

impl fmt::Display for Autopilot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Autopilot::Px4 => "px4",
            Autopilot::ArduPilot => "ardupilot",
        })
    }
}

/// The modes the agent asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// Following our setpoints: PX4 OFFBOARD, ArduPilot GUIDED.
    External,
    /// Stop and hold position: PX4 AUTO.LOITER, ArduPilot BRAKE.
    Hold,
    /// Land where it is: PX4 AUTO.LAND, ArduPilot LAND.
    Land,
}

/// PX4 main modes and AUTO sub-modes (`px4_custom_mode.h`).
const PX4_MAIN_AUTO: u32 = 4;
const PX4_MAIN_OFFBOARD: u32 = 6;
const PX4_AUTO_LOITER: u32 = 3;
const PX4_AUTO_LAND: u32 = 6;
/// ArduCopter mode numbers.
const COPTER_GUIDED: u32 = 4;
const COPTER_LAND: u32 = 9;
const COPTER_BRAKE: u32 = 17;

impl Autopilot {
    /// The heartbeat's `autopilot` value of this firmware.
    pub fn mav_autopilot(self) -> MavAutopilot {
        match self {
            Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Autopilot::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        }
    }

    /// (main mode, sub mode) for PX4, (mode number, 0) for ArduPilot.
    fn mode_numbers(self, mode: FlightMode) -> (u32, u32) {
        match (self, mode) {
            (Autopilot::Px4, FlightMode::External) => (PX4_MAIN_OFFBOARD, 0),
            (Autopilot::Px4, FlightMode::Hold) => (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
            (Autopilot::Px4, FlightMode::Land) => (PX4_MAIN_AUTO, PX4_AUTO_LAND),
            (Autopilot::ArduPilot, FlightMode::External) => (COPTER_GUIDED, 0),
            (Autopilot::ArduPilot, FlightMode::Hold) => (COPTER_BRAKE, 0),
            (Autopilot::ArduPilot, FlightMode::Land) => (COPTER_LAND, 0),
        }
    }

    /// The heartbeat `custom_mode` of `mode`: PX4 packs main mode in byte 2 and sub mode in
    /// byte 3; ArduPilot sends the mode number.
    pub fn custom_mode(self, mode: FlightMode) -> u32 {
        let (main, sub) = self.mode_numbers(mode);
        match self {
            Autopilot::Px4 => (main << 16) | (sub << 24),
            Autopilot::ArduPilot => main,
        }
    }

    /// Which of our modes a heartbeat's `custom_mode` is, if any.
    pub fn mode_of(self, custom_mode: u32) -> Option<FlightMode> {
        [FlightMode::External, FlightMode::Hold, FlightMode::Land]
            .into_iter()
            .find(|&m| self.custom_mode(m) == custom_mode)
    }

    /// `MAV_CMD_DO_SET_MODE` for `mode` (param2 main/custom mode, param3 PX4's sub mode).
    pub fn set_mode(self, mode: FlightMode, target: Target) -> COMMAND_LONG_DATA {
        let (main, sub) = self.mode_numbers(mode);
        command(
            target,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                main as f32,
                sub as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        )
    }

    /// ArduCopter's `MAV_CMD_NAV_TAKEOFF` to `height` above home (required in GUIDED: position
    /// targets alone do not lift it off). PX4 takes off by a setpoint above the vehicle instead.
    pub fn takeoff(self, height: Metres, target: Target) -> Option<COMMAND_LONG_DATA> {
        match self {
            Autopilot::Px4 => None,
            Autopilot::ArduPilot => Some(command(
                target,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, height.0 as f32],
            )),
        }
    }
}

/// The system and component that commands are addressed to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// MAVLink system id of the vehicle.
    pub system: u8,
    /// Its autopilot component (1).
    pub component: u8,
}

fn command(target: Target, command: MavCmd, p: [f32; 7]) -> COMMAND_LONG_DATA {
    COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.system,
        target_component: target.component,
        confirmation: 0,
    }
}

/// The agent's own 1 Hz heartbeat: an onboard controller, not an autopilot (ArduPilot's GCS
/// failsafe and PX4's offboard link checks look for it).
pub fn companion_heartbeat() -> HEARTBEAT_DATA {
    HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: super::dialect::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_numbers_round_trip() {
        assert_eq!(Autopilot::Px4.custom_mode(FlightMode::External), 6 << 16);
        assert_eq!(
            Autopilot::Px4.custom_mode(FlightMode::Land),
            (4 << 16) | (6 << 24)
        );
        assert_eq!(Autopilot::ArduPilot.custom_mode(FlightMode::External), 4);
        for ap in [Autopilot::Px4, Autopilot::ArduPilot] {
            for m in [FlightMode::External, FlightMode::Hold, FlightMode::Land] {
                assert_eq!(ap.mode_of(ap.custom_mode(m)), Some(m));
            }
        }
        // ArduPilot STABILIZE (0) is none of ours.
        assert_eq!(Autopilot::ArduPilot.mode_of(0), None);
    }

    #[test]
    fn commands_per_autopilot() {
        let t = Target {
            system: 1,
            component: 1,
        };
        let c = Autopilot::Px4.set_mode(FlightMode::Hold, t);
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.param1, c.param2, c.param3), (1.0, 4.0, 3.0));
        let c = Autopilot::ArduPilot.set_mode(FlightMode::Hold, t);
        assert_eq!((c.param2, c.param3), (17.0, 0.0));
        assert!(Autopilot::Px4.takeoff(Metres(1.0), t).is_none());
        let c = Autopilot::ArduPilot.takeoff(Metres(1.5), t).unwrap();
        assert_eq!((c.command, c.param7), (MavCmd::MAV_CMD_NAV_TAKEOFF, 1.5));
    }
}
