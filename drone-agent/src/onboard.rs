//! The onboard fallback (cargo feature `onboard`): when no edge answers, the companion
//! computer localizes the frame itself against a small map of the flight's area. Its search
//! starts from the track the edge's fixes laid (a [`Tracker`] fed every edge fix), so it
//! searches a small circle, and each frame has a reduced time budget. The mapping between the
//! wire and the engine is the edge's own ([`wildfix_engine::wire`]).

use std::path::Path;
use std::time::{Duration, Instant};

use wildfix_engine::engine::{self, EngineConfig};
use wildfix_engine::localizer::Localizer;
use wildfix_engine::tracking::{Tracker, TrackerParams};
use wildfix_engine::wire;
use wildfix_geo::{Fix, Heading};
use wildfix_protocol::{FixStatus, Frame, Position};

use crate::AgentError;

/// The companion computer's localizer and the flight's track.
pub struct Onboard {
    localizer: Localizer,
    tracker: Tracker,
    budget: Duration,
}

impl Onboard {
    /// Loads ONNX Runtime and the map (a `build-map` cache, or its sources); each frame
    /// localized onboard gets at most `budget`.
    ///
    /// # Errors
    /// [`AgentError::Invalid`] when the runtime, the models or the map cannot be loaded.
    pub fn open(map: &Path, budget: Duration) -> Result<Self, AgentError> {
        let fail = |e: wildfix_engine::EngineError| {
            AgentError::Invalid(format!("onboard map {}: {e}", map.display()))
        };
        wildfix_engine::onnx::init_runtime().map_err(fail)?;
        let localizer = engine::build(&EngineConfig::new(map), |_, _| {}).map_err(fail)?;
        Ok(Self {
            localizer,
            tracker: Tracker::new(TrackerParams::default()),
            budget,
        })
    }

    /// An edge's fix of the frame taken at `taken_us`: the track grows.
    pub fn follow(&mut self, taken_us: u64, position: &Position) {
        let fix = Fix {
            position: position.point,
            error_estimate: position.horizontal_error,
            confidence: f64::from(position.confidence),
            heading: Heading::from_degrees(position.heading.0).unwrap_or_default(),
            inliers: position.inliers as usize,
        };
        self.tracker.update(seconds(taken_us), &fix);
    }

    /// Localizes `frame` here, within the budget, from the track's prior.
    pub fn localize(&mut self, frame: &Frame) -> FixStatus {
        let request = wire::photo_request(frame.clone(), Instant::now() + self.budget);
        let t = seconds(frame.capture_time_us);
        let outcome = self.tracker.localize(&self.localizer, &request, t);
        wire::sanitized(wire::fix_status(&outcome, self.tracker.velocity()))
    }
}

fn seconds(unix_us: u64) -> f64 {
    unix_us as f64 / 1e6
}
