//! # wildfix localization engine
//!
//! Drone photo + georeferenced satellite map in, latitude/longitude (or an explicit no-fix
//! with its reason) out. No networking here: the `edge-server` binary and the Zenoh service
//! are thin shells around [`localizer::Localizer`].
//!
//! The path of a photo, one module per step:
//! [`photo`] (decode at the size needed, warp to a north-up nadir view at the resolution of
//! the chosen level of the [`map_index`] pyramid) ->
//! [`method`] (photo-to-map point pairs: [`features`] on ONNX Runtime via [`onnx`], matched by
//! [`matching`] against the [`map_index`] built once; or the [`template`] baseline) ->
//! [`geometry`] (RANSAC homography, shape checks) -> [`localizer`] (checks, point below the
//! drone through [`camera`], or through [`calibration`] when the field of view was guessed,
//! lat/lon through [`map`]'s georeference, error and confidence with the [`localizability`]
//! of the map there, ending in an [`outcome`]) -> [`tracking`]
//! (previous fix as the next prior). [`terrain`] gives the ground height under a photo when
//! altitudes are above take-off or sea level.
//! [`batch`] runs a dataset through it. Photo metadata and the results schema are
//! `wildfix-dataset`'s, plots `wildfix-eval`'s, and `wildfix-sim` renders test flights with
//! truth from a [`map::Map`]. With the `wire` feature, `wire` maps protocol frames to
//! requests and outcomes to protocol statuses.

#![warn(missing_docs)]

pub mod batch;
pub mod calibration;
pub mod camera;
pub mod engine;
mod error;
pub mod features;
pub mod geometry;
pub mod localizability;
pub mod localizer;
pub mod map;
pub mod map_index;
pub mod matching;
pub mod method;
pub mod onnx;
pub mod outcome;
pub mod photo;
pub mod retrieval;
pub mod template;
pub mod terrain;
pub mod tracking;
#[cfg(feature = "wire")]
pub mod wire;

pub use error::EngineError;
pub use outcome::{NoFixReason, Outcome, StageTimes};
