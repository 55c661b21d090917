//! Feature extraction: a grayscale image in, keypoints with descriptors out.
//!
//! The [`Extractor`] trait is the seam between the pipeline and a concrete detector
//! (XFeat by default, ALIKED as the second backend). Everything here works in the pixel
//! coordinates of the image it was given; mapping to photo or map coordinates is the
//! caller's business.

pub mod aliked;
pub mod xfeat;

use image::GrayImage;

use crate::EngineError;

/// Keypoints, their scores and L2-normalised descriptors of one image.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Features {
    /// Keypoint positions `[x, y]` in pixels of the input image (x right, y down).
    pub keypoints: Vec<[f32; 2]>,
    /// Detector score of each keypoint (higher is better).
    pub scores: Vec<f32>,
    /// Row-major descriptors, `dim` floats per keypoint, each row L2-normalised.
    pub descriptors: Vec<f32>,
    /// Descriptor length.
    pub dim: usize,
}

impl Features {
    /// An empty set with descriptors of length `dim`.
    pub fn empty(dim: usize) -> Self {
        Self {
            dim,
            ..Self::default()
        }
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True when there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }

    /// Appends keypoint `i` of `other` (same `dim`).
    pub fn push_from(&mut self, other: &Features, i: usize) {
        self.keypoints.push(other.keypoints[i]);
        self.scores.push(other.scores[i]);
        self.descriptors.extend_from_slice(other.descriptor(i));
    }

    /// The subset of keypoints for which `keep` is true, in order.
    pub fn filter(&self, mut keep: impl FnMut(usize, [f32; 2]) -> bool) -> Features {
        let mut out = Features::empty(self.dim);
        for i in 0..self.len() {
            if keep(i, self.keypoints[i]) {
                out.push_from(self, i);
            }
        }
        out
    }
}

/// A keypoint detector and descriptor.
pub trait Extractor: Send + Sync {
    /// Short name used in reports and cache headers, e.g. `"xfeat"`.
    fn name(&self) -> &'static str;
    /// Identity of the model weights (their SHA-256), stored in map caches so a cache built
    /// with other weights is rejected.
    fn model_id(&self) -> &str;
    /// Detects at most `max_keypoints` keypoints in `image` and describes them.
    fn extract(&self, image: &GrayImage, max_keypoints: usize) -> Result<Features, EngineError>;
}
