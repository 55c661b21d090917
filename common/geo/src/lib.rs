//! # wildfix geo types
//!
//! One type per concept, shared by the protocol, the engine, the drone agent and the
//! autopilot link: [`LatLon`] (validated WGS-84 degrees), a position [`Fix`], an [`Attitude`], [`Metres`], [`Degrees`], [`Heading`],
//! [`Prior`] (where a drone is believed to be), offsets on the local tangent plane
//! ([`EastNorth`]) and in the autopilot's north-east-down frame ([`Ned`]), and [`UnixMicros`],
//! the one wall clock.
//!
//! Newtypes keep latitude and longitude, metres and degrees from being swapped by accident.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

mod attitude;
mod fix;
mod latlon;
mod ned;
mod time;
mod units;

pub use attitude::Attitude;
pub use fix::Fix;
pub use latlon::{Area, EastNorth, InvalidLatLon, LatLon, Prior, EARTH_RADIUS_M};
pub use ned::{Ned, Offset};
pub use time::UnixMicros;
pub use units::{Degrees, Heading, Metres};
