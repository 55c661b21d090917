//! Between the wire and the engine (cargo feature `wire`): a protocol [`Frame`] becomes a
//! [`PhotoRequest`], an engine [`Outcome`] becomes the protocol [`FixStatus`]. One mapping for
//! the edge's service and for a drone agent that localizes onboard.

use std::time::Instant;

use crate::localizer::{Cancel, PhotoRequest};
use crate::{NoFixReason, Outcome};
use wildfix_geo::EastNorth;
use wildfix_protocol::{
    Degrees, DropReason, FixStatus, Frame, NoFixCode, Position, Velocity, MAX_REASON_BYTES,
};

/// The engine request for a decoded (hence validated) frame, to be answered by `deadline`.
/// The JPEG is moved, not copied.
pub fn photo_request(frame: Frame, deadline: Instant) -> PhotoRequest {
    PhotoRequest {
        altitude: Some(frame.altitude.agl.0),
        yaw_deg: frame.attitude.yaw.map(|d| d.0),
        pitch_deg: Some(frame.attitude.pitch.0),
        roll_deg: Some(frame.attitude.roll.0),
        hfov_deg: frame.hfov.map(|d| d.0),
        prior: frame.prior,
        deadline: Some(deadline),
        cancel: Cancel::default(),
        bytes: frame.jpeg,
    }
}

/// The machine-readable code of an engine no-fix reason.
pub fn no_fix_code(reason: &NoFixReason) -> NoFixCode {
    match reason {
        NoFixReason::UnreadableImage(_) | NoFixReason::NoFeatures { .. } => NoFixCode::BadImage,
        NoFixReason::InvalidMetadata(_) => NoFixCode::BadAttitude,
        NoFixReason::OutOfMap => NoFixCode::OutsideMap,
        NoFixReason::TooFewInliers { .. } => NoFixCode::TooFewInliers,
        NoFixReason::Ambiguous { .. } | NoFixReason::LowConfidence { .. } => {
            NoFixCode::LowConfidence
        }
        NoFixReason::DegenerateGeometry(_) => NoFixCode::Implausible,
        NoFixReason::Internal(_) => NoFixCode::Internal,
        // A cancelled search has its own status (`fix_status`); by code it ran out of time.
        NoFixReason::Deadline { .. } | NoFixReason::Cancelled { .. } => NoFixCode::Deadline,
    }
}

/// `text` cut to the protocol's reason limit, at a character boundary.
pub fn reason_text(text: &str) -> String {
    let mut end = text.len().min(MAX_REASON_BYTES);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text[..end].to_owned()
}

/// The status for an engine outcome; `velocity` is the drone's tracked ground velocity.
pub fn fix_status(outcome: &Outcome, velocity: Option<EastNorth>) -> FixStatus {
    match &outcome.result {
        Ok(fix) => FixStatus::Fix(Position {
            point: fix.position,
            horizontal_error: fix.error_estimate,
            heading: Degrees(fix.heading.degrees()),
            velocity: velocity.map(|v| Velocity {
                east_mps: v.east.0,
                north_mps: v.north.0,
            }),
            inliers: u32::try_from(fix.inliers).unwrap_or(u32::MAX),
            confidence: fix.confidence.clamp(0.0, 1.0) as f32,
        }),
        Err(NoFixReason::Cancelled { .. }) => FixStatus::Dropped {
            reason: DropReason::Cancelled,
        },
        Err(reason) => FixStatus::NoFix {
            code: no_fix_code(reason),
            reason: reason_text(&reason.to_string()),
        },
    }
}

/// A status that is still valid when the engine's numbers are not (a fix with a velocity
/// beyond the protocol's range, say): the fix without velocity, else an internal no-fix.
pub fn sanitized(status: FixStatus) -> FixStatus {
    match status {
        FixStatus::Fix(p) if p.validate().is_err() => {
            let without_velocity = Position {
                velocity: None,
                ..p
            };
            match without_velocity.validate() {
                Ok(()) => FixStatus::Fix(without_velocity),
                Err(e) => FixStatus::NoFix {
                    code: NoFixCode::Internal,
                    reason: reason_text(&format!("engine result out of range: {e}")),
                },
            }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StageTimes;
    use wildfix_geo::{Heading, LatLon, Metres};

    #[test]
    fn maps_outcomes_and_cuts_reasons() {
        let fix = wildfix_geo::Fix {
            position: LatLon::new(60.4, 22.46).unwrap(),
            error_estimate: Metres(3.0),
            confidence: 1.2,
            heading: Heading::from_degrees(-10.0).unwrap(),
            inliers: 150,
        };
        let outcome = Outcome {
            result: Ok(fix),
            times: StageTimes::default(),
            shortlist: Vec::new(),
        };
        let v = EastNorth {
            east: Metres(5000.0),
            north: Metres(0.0),
        };
        let FixStatus::Fix(p) = sanitized(fix_status(&outcome, Some(v))) else {
            panic!("a fix")
        };
        assert_eq!(
            p.velocity, None,
            "out-of-range velocity is dropped, the fix kept"
        );
        assert_eq!(p.confidence, 1.0);
        assert!((p.heading.0 - 350.0).abs() < 1e-9);
        let no = Outcome {
            result: Err(NoFixReason::TooFewInliers {
                found: 3,
                needed: 30,
            }),
            times: StageTimes::default(),
            shortlist: Vec::new(),
        };
        assert!(matches!(
            fix_status(&no, None),
            FixStatus::NoFix {
                code: NoFixCode::TooFewInliers,
                ..
            }
        ));
        // The engine failing is the edge's problem, never the photo's geometry.
        assert_eq!(
            no_fix_code(&NoFixReason::Internal("ONNX Runtime: out of memory".into())),
            NoFixCode::Internal
        );
        let long = "é".repeat(300);
        let cut = reason_text(&long);
        assert!(cut.len() <= MAX_REASON_BYTES && cut.chars().all(|c| c == 'é'));
    }
}
