//! # wildfix drone agent
//!
//! The drone side of edge offload: photos from the camera (here: a replayed dataset, see
//! [`source`], each read when it is due) are shrunk to the uplink's budget with their attitude
//! ([`prepare`]), queued so capture never waits ([`replay`], through the pacing loop it shares
//! with live flight), and sent to an edge server as Zenoh queries ([`link`]). Every frame ends
//! as exactly one row ([`rows`]: the protocol's answer, written in `wildfix-dataset`'s results
//! CSV columns), whether it got a fix, a no-fix, was dropped or never reached an edge; the
//! Zenoh session comes from `wildfix-net`. With the
//! `autopilot` feature (on by default), [`live`] flies a live [`camera`] (RTSP, V4L2 with the
//! `v4l2` feature, a folder) with the flight controller's telemetry at each frame's capture
//! time and forwards fixes to it through `wildfix-autopilot`, which also flies the binary's
//! offboard missions. [`stop`] ends a run cleanly on SIGINT/SIGTERM.
//!
//! The agent carries no matcher: it depends on the protocol, geo, dataset and net crates (and
//! the autopilot's), never on `wildfix-engine`, ONNX Runtime or a model; localization happens
//! on the edge. Only with the `onboard` feature (off by default) does [`onboard`] bring the
//! engine along, to localize on the companion computer while no edge answers.

#![warn(missing_docs)]

#[cfg(feature = "autopilot")]
pub mod camera;
mod error;
pub mod link;
#[cfg(feature = "autopilot")]
pub mod live;
#[cfg(feature = "onboard")]
pub mod onboard;
mod pace;
pub mod prepare;
pub mod replay;
pub mod rows;
pub mod source;
pub mod stop;

pub use error::AgentError;
