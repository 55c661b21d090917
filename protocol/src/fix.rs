//! The edge -> drone message: the answer to one frame.

use serde::{Deserialize, Serialize};

use crate::error::{check_f32, check_f64, check_text, ProtocolError};
use wildfix_geo::{Degrees, Heading, LatLon, Metres};

use crate::{DroneId, WorkerId};

/// Longest accepted free-text reason, in bytes.
pub const MAX_REASON_BYTES: usize = 256;
/// Largest accepted velocity component, in m/s: far above any drone, so only garbage trips it.
pub const MAX_SPEED_MPS: f64 = 1_000.0;

/// The answer to one [`crate::Frame`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fix {
    /// The drone the frame came from.
    pub drone_id: DroneId,
    /// The frame's sequence number.
    pub seq: u64,
    /// The edge worker that answered: an operator's view colours and counts by it.
    pub worker_id: WorkerId,
    /// What came of it. Position data lives only in [`FixStatus::Fix`], so a
    /// fix always has a position and a no-fix never does.
    pub status: FixStatus,
    /// Where the server's time went.
    pub latency: LatencyBreakdown,
}

/// Outcome of matching one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FixStatus {
    /// Matched: a position.
    Fix(Position),
    /// Processed but not matched.
    NoFix {
        /// Machine-readable reason.
        code: NoFixCode,
        /// Human-readable detail, at most [`MAX_REASON_BYTES`].
        reason: String,
    },
    /// Not processed at all.
    Dropped {
        /// Why.
        reason: DropReason,
    },
}

/// A matched position and its quality.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Position {
    /// Where the camera was.
    pub point: LatLon,
    /// Estimated horizontal error (1 sigma) in metres, >= 0.
    pub horizontal_error: Metres,
    /// Camera heading from the match, degrees clockwise from north, in [0, 360].
    pub heading: Degrees,
    /// Ground velocity, when the server is tracking this drone.
    pub velocity: Option<Velocity>,
    /// RANSAC inliers supporting the match.
    pub inliers: u32,
    /// Match confidence in [0, 1].
    pub confidence: f32,
}

/// Ground velocity in a local east/north frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Velocity {
    /// Eastward speed in m/s.
    pub east_mps: f64,
    /// Northward speed in m/s.
    pub north_mps: f64,
}

/// Why a processed frame gave no fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum NoFixCode {
    /// Too few feature matches survived RANSAC.
    TooFewInliers,
    /// A match was found but scored too low to trust.
    LowConfidence,
    /// The search area is outside the loaded map.
    OutsideMap,
    /// The camera was not pointing usefully at the ground (e.g. near the horizon).
    BadAttitude,
    /// The image could not be decoded or has too little texture.
    BadImage,
    /// The match was geometrically implausible (jump, degenerate homography).
    Implausible,
    /// A server-side error.
    Internal,
    /// The frame's time budget ran out before a confident match was found.
    Deadline,
}

/// Why a frame was not processed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DropReason {
    /// It was too old by the time a worker got to it.
    Stale,
    /// The worker's queue was full.
    QueueFull,
    /// It failed decoding or validation.
    Malformed,
    /// No edge worker was reachable (set by the drone side).
    EdgeUnavailable,
    /// No reply in time (set by the drone side).
    Timeout,
    /// The drone sends faster than the rate the coordinator granted it.
    OverRate,
    /// The drone had moved on before it was answered: its own timeout passed, or a newer
    /// frame of it arrived (a drone sends one frame at a time).
    Cancelled,
}

/// Server-side time spent on one frame, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LatencyBreakdown {
    /// Waiting in the worker's queue.
    pub queue_us: u64,
    /// JPEG decoding.
    pub decode_us: u64,
    /// Feature extraction.
    pub extract_us: u64,
    /// Feature matching.
    pub match_us: u64,
    /// RANSAC / pose estimation.
    pub ransac_us: u64,
    /// End to end on the server, from receipt to reply.
    pub total_us: u64,
}

impl NoFixCode {
    /// Stable snake_case name (metric labels, JSON), the same in every version.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::TooFewInliers => "too_few_inliers",
            Self::LowConfidence => "low_confidence",
            Self::OutsideMap => "outside_map",
            Self::BadAttitude => "bad_attitude",
            Self::BadImage => "bad_image",
            Self::Implausible => "implausible",
            Self::Internal => "internal",
            Self::Deadline => "deadline",
        }
    }
}

impl DropReason {
    /// Stable snake_case name (metric labels, JSON), the same in every version.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stale => "stale",
            Self::QueueFull => "queue_full",
            Self::Malformed => "malformed",
            Self::EdgeUnavailable => "edge_unavailable",
            Self::Timeout => "timeout",
            Self::OverRate => "over_rate",
            Self::Cancelled => "cancelled",
        }
    }
}

impl Fix {
    /// The position, if this is a fix.
    pub fn position(&self) -> Option<&Position> {
        match &self.status {
            FixStatus::Fix(p) => Some(p),
            FixStatus::NoFix { .. } | FixStatus::Dropped { .. } => None,
        }
    }

    /// Check every field. [`crate::encode`] calls this.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        match &self.status {
            FixStatus::Fix(p) => p.validate(),
            FixStatus::NoFix { reason, .. } => check_text("reason", reason, MAX_REASON_BYTES),
            FixStatus::Dropped { .. } => Ok(()),
        }
    }
}

impl Position {
    /// The position as a [`wildfix_geo::Fix`] (the results schema's and the engine's fix).
    pub fn to_fix(&self) -> wildfix_geo::Fix {
        wildfix_geo::Fix {
            position: self.point,
            error_estimate: self.horizontal_error,
            confidence: f64::from(self.confidence),
            // A validated position's heading is finite, so this never falls back.
            heading: Heading::from_degrees(self.heading.0).unwrap_or_default(),
            inliers: self.inliers as usize,
        }
    }

    /// Check that every number is finite and in range.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_f64(
            "position.horizontal_error",
            self.horizontal_error.0,
            |v| v >= 0.0,
            ">= 0 m",
        )?;
        check_f64(
            "position.heading",
            self.heading.0,
            |v| (0.0..=360.0).contains(&v),
            "[0, 360]",
        )?;
        if let Some(v) = &self.velocity {
            let ok = |s: f64| s.abs() <= MAX_SPEED_MPS;
            check_f64("velocity.east_mps", v.east_mps, ok, "|v| <= 1000 m/s")?;
            check_f64("velocity.north_mps", v.north_mps, ok, "|v| <= 1000 m/s")?;
        }
        check_f32(
            "position.confidence",
            self.confidence,
            |v| (0.0..=1.0).contains(&v),
            "[0, 1]",
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid fix with a tracked velocity.
    pub(crate) fn sample_fix() -> Fix {
        Fix {
            drone_id: DroneId::new("m30t-07").unwrap(),
            seq: 42,
            worker_id: WorkerId::new("edge-a1").unwrap(),
            status: FixStatus::Fix(Position {
                point: LatLon::new(47.397_123_4, 8.545_678_9).unwrap(),
                horizontal_error: Metres(3.2),
                heading: Degrees(347.7),
                velocity: Some(Velocity {
                    east_mps: 1.5,
                    north_mps: -12.0,
                }),
                inliers: 187,
                confidence: 0.93,
            }),
            latency: LatencyBreakdown {
                queue_us: 800,
                decode_us: 4_000,
                extract_us: 21_000,
                match_us: 9_000,
                ransac_us: 1_200,
                total_us: 36_500,
            },
        }
    }

    #[test]
    fn position_only_on_fix() {
        let mut f = sample_fix();
        f.validate().unwrap();
        assert_eq!(f.position().unwrap().inliers, 187);
        f.status = FixStatus::NoFix {
            code: NoFixCode::TooFewInliers,
            reason: "12 inliers < 30".into(),
        };
        f.validate().unwrap();
        assert!(f.position().is_none());
        f.status = FixStatus::Dropped {
            reason: DropReason::QueueFull,
        };
        f.validate().unwrap();
        assert!(f.position().is_none());
    }

    #[test]
    fn rejects_bad_positions() {
        let with = |edit: fn(&mut Position)| {
            let mut f = sample_fix();
            if let FixStatus::Fix(p) = &mut f.status {
                edit(p);
            }
            f.validate()
        };
        assert!(with(|p| p.horizontal_error = Metres(-1.0)).is_err());
        assert!(with(|p| p.heading = Degrees(400.0)).is_err());
        assert!(with(|p| p.confidence = f32::NAN).is_err());
        assert!(with(|p| p.confidence = 1.01).is_err());
        assert!(with(|p| p.velocity = Some(Velocity {
            east_mps: f64::INFINITY,
            north_mps: 0.0
        }))
        .is_err());
        assert!(with(|p| p.velocity = None).is_ok());
    }

    #[test]
    fn rejects_long_reason() {
        let mut f = sample_fix();
        f.status = FixStatus::NoFix {
            code: NoFixCode::Internal,
            reason: "x".repeat(MAX_REASON_BYTES + 1),
        };
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::TextTooLong {
                field: "reason",
                ..
            })
        ));
    }
}
