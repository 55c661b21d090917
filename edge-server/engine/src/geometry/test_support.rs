//! Fixtures of the geometry tests: a known homography and synthetic correspondences.

use nalgebra::{Matrix3, Point2};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::{Homography, PointPair};

pub(super) const PHOTO_W: f64 = 1000.0;
pub(super) const PHOTO_H: f64 = 750.0;
pub(super) const MAP_SIZE: f64 = 5000.0;

/// Similarity (scale, rotation from +x towards +y) about the photo centre, with a
/// perspective part, placed at `centre` in the map.
pub(super) fn true_homography(
    scale: f64,
    rot_deg: f64,
    persp: (f64, f64),
    centre: (f64, f64),
) -> Homography {
    let (s, c) = rot_deg.to_radians().sin_cos();
    let to_centre = Matrix3::new(
        1.0,
        0.0,
        -PHOTO_W / 2.0,
        0.0,
        1.0,
        -PHOTO_H / 2.0,
        0.0,
        0.0,
        1.0,
    );
    let tilt = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, persp.0, persp.1, 1.0);
    let sim = Matrix3::new(
        scale * c,
        -scale * s,
        centre.0,
        scale * s,
        scale * c,
        centre.1,
        0.0,
        0.0,
        1.0,
    );
    Homography::new(sim * tilt * to_centre)
}

pub(super) fn tilted() -> Homography {
    true_homography(1.1, 20.0, (2e-5, -1.5e-5), (2400.0, 2600.0))
}

pub(super) fn gaussian(rng: &mut SmallRng) -> f64 {
    // Box–Muller; 1 − u keeps the logarithm finite.
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

pub(super) fn photo_point(rng: &mut SmallRng) -> Point2<f64> {
    Point2::new(
        rng.random_range(0.0..PHOTO_W),
        rng.random_range(0.0..PHOTO_H),
    )
}

/// `inliers` noisy correspondences of `h` followed by `outliers` uniform ones, shuffled;
/// returns the pairs and whether each is a true inlier. Weights are uninformative.
pub(super) fn synthetic(
    h: &Homography,
    inliers: usize,
    outliers: usize,
    noise: f64,
    seed: u64,
) -> (Vec<PointPair>, Vec<bool>) {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut pairs = Vec::new();
    while pairs.len() < inliers {
        let p = photo_point(&mut rng);
        if let Some(q) = h.apply(p) {
            let q = Point2::new(
                q.x + noise * gaussian(&mut rng),
                q.y + noise * gaussian(&mut rng),
            );
            pairs.push((PointPair::new(p, q, rng.random()), true));
        }
    }
    for _ in 0..outliers {
        let p = photo_point(&mut rng);
        let q = Point2::new(
            rng.random_range(0.0..MAP_SIZE),
            rng.random_range(0.0..MAP_SIZE),
        );
        pairs.push((PointPair::new(p, q, rng.random()), false));
    }
    // Fisher–Yates, so that input order carries no information.
    for k in (1..pairs.len()).rev() {
        pairs.swap(k, rng.random_range(0..=k));
    }
    pairs.into_iter().unzip()
}

/// Largest distance between the two homographies' images over a grid on the photo.
pub(super) fn max_deviation(a: &Homography, b: &Homography) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..=20 {
        for j in 0..=15 {
            let p = Point2::new(PHOTO_W * i as f64 / 20.0, PHOTO_H * j as f64 / 15.0);
            let d = match (a.apply(p), b.apply(p)) {
                (Some(x), Some(y)) => (x - y).norm(),
                _ => f64::INFINITY,
            };
            worst = worst.max(d);
        }
    }
    worst
}

pub(super) fn exact_pairs(h: &Homography, points: &[Point2<f64>]) -> Vec<PointPair> {
    points
        .iter()
        .map(|&p| PointPair::new(p, h.apply(p).unwrap(), 1.0))
        .collect()
}
