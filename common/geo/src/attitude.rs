//! An orientation: roll, pitch and the heading of the image top (or the nose).

use serde::{Deserialize, Serialize};

use crate::{Degrees, Heading};

/// Roll and pitch in degrees and a heading, as the frame that reports them defines them: a
/// camera's (DJI gimbal semantics: pitch -90 = nadir, the heading is the image top's) or a
/// vehicle's (pitch nose up positive, roll right side down positive, the heading is the
/// nose's). A gimbal that reports its yaw relative to the nose gives that offset as the
/// heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    /// Roll in degrees.
    pub roll: Degrees,
    /// Pitch in degrees.
    pub pitch: Degrees,
    /// Heading, clockwise from north.
    pub yaw: Heading,
}

impl Attitude {
    /// A camera looking straight down with the image top towards `yaw`.
    pub fn nadir(yaw: Heading) -> Self {
        Self {
            roll: Degrees(0.0),
            pitch: Degrees(-90.0),
            yaw,
        }
    }
}
