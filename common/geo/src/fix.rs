//! A position fix: where the drone is, how sure, and what supports it.

use serde::{Deserialize, Serialize};

use crate::{Heading, LatLon, Metres};

/// A confident position of the drone (the engine's answer, a results row's fix).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fix {
    /// The point on the ground straight below the drone.
    pub position: LatLon,
    /// Estimated horizontal error (about one standard deviation of the radial error).
    pub error_estimate: Metres,
    /// Confidence in `[0, 1]`; fixes below the localizer's bar are not reported as fixes.
    pub confidence: f64,
    /// Heading of the photo's top edge recovered from the match (clockwise from north).
    pub heading: Heading,
    /// RANSAC inliers supporting the fix.
    pub inliers: usize,
}
