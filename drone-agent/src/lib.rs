//! # wildfix drone agent
//!
//! The drone side of edge offload: photos from the camera (here: a replayed dataset, see
//! [`source`]) are shrunk to the uplink's budget with their attitude ([`prepare`]), queued so
//! capture never waits ([`replay`]), and sent to an edge server as Zenoh queries ([`link`]).
//! Every frame ends as exactly one row of the engine's results CSV ([`rows`]), whether it got a
//! fix, a no-fix, was dropped or never reached an edge. [`net`] builds the Zenoh session both
//! ends use. [`autopilot`] forwards fixes to the flight controller over MAVLink, reads its
//! telemetry for live frames and flies offboard missions behind a safety relay. [`stop`] ends
//! a run cleanly on SIGINT/SIGTERM.
//!
//! The agent reads datasets and writes reports with `wildfix-engine` but never loads ONNX
//! Runtime or a model: localization happens on the edge.

#![warn(missing_docs)]

pub mod autopilot;
mod error;
pub mod link;
pub mod net;
pub mod prepare;
pub mod replay;
pub mod rows;
pub mod source;
pub mod stop;

pub use error::AgentError;
