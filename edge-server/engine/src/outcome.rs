//! What localizing one photo ends in: a [`Fix`] or a [`NoFixReason`], with stage timings.

use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use wildfix_dataset::ResultRow;
use wildfix_geo::{Area, Fix, LatLon};

/// Why a photo did not yield a fix. Every no-fix carries one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum NoFixReason {
    /// The image could not be read or decoded.
    UnreadableImage(String),
    /// Metadata needed to normalise the photo is missing or out of range.
    InvalidMetadata(String),
    /// Too few distinctive features in the photo (water, fog, a featureless field).
    NoFeatures {
        /// Keypoints found.
        found: usize,
    },
    /// The prior region lies entirely outside the map.
    OutOfMap,
    /// The best geometric model had too few inliers.
    TooFewInliers {
        /// Inliers of the best model.
        found: usize,
        /// Inliers required.
        needed: usize,
    },
    /// Two distinct map places matched almost equally well.
    Ambiguous {
        /// Inliers at the best place.
        best: usize,
        /// Inliers at the runner-up.
        second: usize,
    },
    /// The best model failed a sanity check (scale, shear, perspective, heading, or the
    /// position lies over a hole in the map).
    DegenerateGeometry(String),
    /// Confidence fell below the bar.
    LowConfidence {
        /// The confidence reached.
        confidence: f64,
    },
    /// The engine itself failed on this photo (ONNX Runtime, a model): not the photo's fault.
    Internal(String),
    /// The photo's time budget ran out before a match strong enough was found.
    Deadline {
        /// Heading/scale attempts made before it.
        attempts: usize,
    },
    /// The caller cancelled the search: the answer was no longer wanted.
    Cancelled {
        /// Heading/scale attempts made before it.
        attempts: usize,
    },
}

impl fmt::Display for NoFixReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnreadableImage(why) => write!(f, "unreadable image: {why}"),
            Self::InvalidMetadata(why) => write!(f, "invalid metadata: {why}"),
            Self::NoFeatures { found } => write!(f, "too few features in photo ({found})"),
            Self::OutOfMap => write!(f, "search region outside the map"),
            Self::TooFewInliers { found, needed } => {
                write!(f, "too few inliers ({found} < {needed})")
            }
            Self::Ambiguous { best, second } => write!(
                f,
                "ambiguous between map regions ({best} vs {second} inliers)"
            ),
            Self::DegenerateGeometry(why) => write!(f, "degenerate geometry: {why}"),
            Self::LowConfidence { confidence } => write!(f, "low confidence ({confidence:.2})"),
            Self::Internal(why) => write!(f, "internal error: {why}"),
            Self::Deadline { attempts } => {
                write!(f, "deadline reached after {attempts} search attempts")
            }
            Self::Cancelled { attempts } => {
                write!(f, "cancelled after {attempts} search attempts")
            }
        }
    }
}

/// Wall time spent in each stage of the pipeline for one photo.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimes {
    /// Decoding and normalising the photo (rotation, rescale).
    pub decode: Duration,
    /// Feature extraction on the photo.
    pub extract: Duration,
    /// Choosing the map keypoints to match: the prior's region, or the windows retrieval
    /// shortlists for a photo without a prior.
    pub retrieve: Duration,
    /// Descriptor matching.
    pub matching: Duration,
    /// Robust homography estimation and checks.
    pub ransac: Duration,
    /// Everything, end to end.
    pub total: Duration,
}

impl std::ops::AddAssign for StageTimes {
    fn add_assign(&mut self, o: Self) {
        self.decode += o.decode;
        self.extract += o.extract;
        self.retrieve += o.retrieve;
        self.matching += o.matching;
        self.ransac += o.ransac;
        self.total += o.total;
    }
}

/// The result of localizing one photo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// A fix, or why there is none.
    pub result: Result<Fix, NoFixReason>,
    /// Where the time went.
    pub times: StageTimes,
    /// Where a search without a prior looked: the map windows retrieval shortlisted for its
    /// best attempt, most like the photo first (empty when a prior or the whole map was
    /// searched).
    pub shortlist: Vec<Area>,
}

impl Outcome {
    /// The results-CSV row of this outcome for the photo `filename` (the reason as text, the
    /// total time as the latency).
    pub fn to_row(&self, filename: &str, truth: Option<LatLon>) -> ResultRow {
        ResultRow {
            filename: filename.to_owned(),
            result: self.result.clone().map_err(|reason| reason.to_string()),
            latency: self.times.total,
            truth,
            captured_at: None,
            side: None,
        }
    }
}
