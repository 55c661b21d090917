//! Robust estimation of the photo → map homography.
//!
//! The inputs are [`PointPair`]s: a keypoint in the *normalised photo* (the drone photo
//! already turned north-up by its approximate heading and rescaled to the map's ground
//! sampling distance) and its matched keypoint in map-mosaic pixels. The true transform is
//! therefore close to a similarity of scale ≈ 1 and small rotation, plus mild perspective
//! from camera tilt. [`ransac_homography`] exploits that: hypotheses are 2-point
//! similarities (so even 3–10 % inliers need only a few thousand cheap samples), implausible
//! samples are rejected before scoring, and every new best hypothesis is polished into a
//! full homography by iterated DLT refits on its inliers (LO-RANSAC).
//!
//! Coordinates are pixels with x to the right and y *down*, in both images.
//!
//! One job per module: `homography` (the point pairs and the transform), `fit` (DLT and
//! affine least squares), `sample` (sampling order and 2-point similarity hypotheses),
//! `score` (MSAC costs), `ransac` (the consensus loop and local optimisation), `shape`
//! (local shape and the plausibility checks on hypotheses and support).

mod fit;
mod homography;
mod ransac;
mod sample;
mod score;
mod shape;
#[cfg(test)]
mod test_support;

pub use fit::{fit_affine, fit_dlt, fit_dlt_weighted, refit_affine};
pub use homography::{transfer_errors, Homography, PointPair};
pub use ransac::{ransac_homography, HomographyFit, RansacParams};
pub use shape::{shape_at, HomographyShape, PERSPECTIVE_REFERENCE_PX};
