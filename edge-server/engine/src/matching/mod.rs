//! Descriptor matching: two feature sets in, index pairs out.
//!
//! [`Matcher`] is implemented by mutual nearest neighbour (the cheap CPU path, in
//! [`mnn`]) and by the learned LightGlue-family matchers on ONNX Runtime.

pub mod lightglue;
pub mod mnn;

use crate::features::Features;
use crate::EngineError;

/// One correspondence between keypoint `query` of the first set and `train` of the second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index into the query (photo) features.
    pub query: u32,
    /// Index into the train (map) features.
    pub train: u32,
    /// Matcher confidence in `[0, 1]` (cosine similarity for MNN, match probability for LightGlue).
    pub score: f32,
}

/// Size of the image a feature set was extracted from, `(width, height)` in pixels; learned
/// matchers normalise keypoints by it.
pub type ImageSize = (u32, u32);

/// A descriptor matcher.
pub trait Matcher: Send + Sync {
    /// Short name for reports, e.g. `"mnn"`.
    fn name(&self) -> &'static str;
    /// Matches `query` (from an image of `query_size`) against `train` (of `train_size`).
    fn match_features(
        &self,
        query: &Features,
        query_size: ImageSize,
        train: &Features,
        train_size: ImageSize,
    ) -> Result<Vec<Match>, EngineError>;
}
