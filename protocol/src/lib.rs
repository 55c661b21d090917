//! wildfix wire types and Zenoh key expressions: what a drone and an edge
//! server say to each other, and nothing about how it travels.
//!
//! - [`Frame`] (drone -> edge): a JPEG with the attitude and altitude it was taken at.
//! - [`Fix`] (edge -> drone): a position, or why there is none.
//! - [`EdgeStatus`]: an edge worker's heartbeat; [`Assignment`]: coordinator -> drone;
//!   [`FleetReport`]: the coordinator's view, for operators.
//! - [`keys`]: the Zenoh key expressions they travel on.
//!
//! [`encode`] validates and writes a message; [`decode_frame`], [`decode_fix`],
//! [`decode_status`], [`decode_assignment`] and [`decode_fleet`] are the trust boundary: they
//! refuse oversized, malformed, out-of-range or wrong-version input with a
//! [`ProtocolError`] saying why, and never panic. See [`wire`] for the layout.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

mod error;
mod fix;
mod fleet;
mod frame;
mod ids;
pub mod jpeg;
pub mod keys;
mod status;
mod units;
pub mod wire;

pub use error::ProtocolError;
pub use fix::{
    DropReason, Fix, FixStatus, LatencyBreakdown, NoFixCode, Position, Velocity, MAX_REASON_BYTES,
    MAX_SPEED_MPS,
};
pub use fleet::{DroneSummary, FleetReport, LastFix, MAX_LISTED_WORKERS};
pub use frame::{
    Altitude, AltitudeSource, Attitude, Frame, MAX_AGE_AT_SEND_US, MAX_ALTITUDE_AGL_M,
    MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, MAX_PRIOR_RADIUS_M, MAX_TIMEOUT_MS,
};
pub use ids::{DroneId, WorkerId, MAX_ID_LEN};
pub use status::{
    Assignment, DroneClock, EdgeStatus, LatencyPercentiles, MAX_ASSIGNED_FPS, MAX_LISTED_DRONES,
};
// The geo types every message is made of, so a protocol user needs no second import.
pub use wildfix_geo::{Area, Degrees, LatLon, Metres, Prior};
pub use wire::{
    decode, decode_assignment, decode_fix, decode_fleet, decode_frame, decode_status, encode,
    Message, MessageKind, MAX_FLEET_BYTES, MAX_FRAME_BYTES, MAX_SMALL_MESSAGE_BYTES,
    PROTOCOL_VERSION,
};
