//! # wildfix autopilot link
//!
//! Flight-controller integration over MAVLink: vision fixes (edge [`Position`]s with their
//! capture time) into PX4/ArduPilot as a GPS (`GPS_INPUT`, optionally NMEA), the autopilot's
//! telemetry (the camera attitude of live frames), and offboard waypoint control behind a
//! safety relay. See `docs/MAVLINK.md`. Knows the protocol and geo types, not the agent: the
//! drone agent turns its frames into fixes and its photos' attitude from [`telemetry`].
//!
//! Pure logic, unit-tested and free of I/O: [`gps_input`] (fix -> `GPS_INPUT`), [`nmea`]
//! (GGA/RMC), [`gate`] (output rate and fix age), [`telemetry`] (autopilot messages ->
//! attitude/altitude/position), [`modes`] (per-autopilot flight modes and commands),
//! [`safety`] (the relay's checks), [`mission`] (waypoint files) and [`navigator`] (the
//! ARMED -> TAKE_OFF -> MISSION -> LAND state machine).
//!
//! The thin I/O shell: [`connection`] (the MAVLink link and its receive thread), [`forward`]
//! (fixes to the autopilot) and [`offboard`] (the control loop).
//!
//! [`Position`]: wildfix_protocol::Position

#![warn(missing_docs)]

pub mod connection;
pub mod forward;
pub mod gate;
pub mod gps_input;
pub mod mission;
pub mod modes;
pub mod navigator;
pub mod nmea;
pub mod offboard;
pub mod safety;
pub mod telemetry;

/// The MAVLink dialect spoken to the flight controller (ardupilotmega includes common).
pub use mavlink::dialects::ardupilotmega as dialect;

/// Everything that can stop the link to the flight controller.
#[derive(Debug, thiserror::Error)]
pub enum AutopilotError {
    /// A MAVLink or NMEA address that cannot be parsed.
    #[error("bad address {address:?}: {why}")]
    Address {
        /// The address as given.
        address: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// The link could not be opened or a message could not be sent.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// No heartbeat from the flight controller in time.
    #[error("no HEARTBEAT from the flight controller within {0:?}")]
    NoHeartbeat(std::time::Duration),
    /// The flight controller is not the autopilot we were told to drive.
    #[error("flight controller reports autopilot {found}, expected {expected}")]
    WrongAutopilot {
        /// What `--autopilot` said.
        expected: modes::Autopilot,
        /// What the heartbeat said.
        found: String,
    },
    /// A mission file that cannot be read or parsed.
    #[error("mission {path}: {why}")]
    Mission {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        why: String,
    },
    /// An option out of range.
    #[error("invalid option: {0}")]
    Invalid(String),
    /// The mission did not finish in time; hold was commanded.
    #[error("mission not done within {0:?}: commanded hold")]
    MissionTimeout(std::time::Duration),
    /// The safety relay stopped the flight.
    #[error("safety relay stopped the flight: {0}")]
    Safety(#[from] safety::SafetyViolation),
}
