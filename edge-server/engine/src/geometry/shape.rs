//! Plausibility checks: the local shape (scale, rotation, stretch, perspective) of a
//! homography, the admissible bounds on it, and the spread of the supporting points.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::homography::Homography;
use super::ransac::RansacParams;
use super::sample::{Data, Similarity};

/// Photo extent (pixels) over which [`HomographyShape::perspective`] is measured.
pub const PERSPECTIVE_REFERENCE_PX: f64 = 1000.0;

/// The final inliers' photo points must spread, along their thinnest direction, by at least
/// this many thresholds (standard deviation); otherwise the homography is extrapolated
/// from a blob and is rejected.
const MIN_SPREAD_THRESHOLDS: f64 = 3.0;

/// Minimum ratio of the thinnest to the widest standard deviation of the final inliers'
/// photo points: nearly collinear support leaves the perspective part unconstrained.
const MIN_SPREAD_ASPECT: f64 = 0.05;

/// Admissible hypothesis shapes, precomputed for cheap tests.
pub(super) struct Bounds {
    scale_min: f64,
    scale_max: f64,
    cos_max_rotation: f64,
    max_rotation_deg: f64,
}

impl Bounds {
    pub(super) fn new(params: &RansacParams) -> Self {
        let max_rotation_deg = params.max_rotation_deg.min(180.0);
        Self {
            scale_min: params.scale_range.0,
            scale_max: params.scale_range.1,
            cos_max_rotation: max_rotation_deg.to_radians().cos(),
            max_rotation_deg,
        }
    }

    /// Scale and rotation test without square roots of every sample.
    pub(super) fn accepts_similarity(&self, s: &Similarity) -> bool {
        let scale2 = s.a * s.a + s.b * s.b;
        let admissible = self.scale_min * self.scale_min..=self.scale_max * self.scale_max;
        // cos(rotation) = a / scale.
        admissible.contains(&scale2) && s.a >= self.cos_max_rotation * scale2.sqrt()
    }

    pub(super) fn accepts_shape(&self, shape: &HomographyShape) -> bool {
        !shape.reflected
            && shape.scale >= self.scale_min
            && shape.scale <= self.scale_max
            && shape.rotation_deg.abs() <= self.max_rotation_deg
    }
}

impl Data {
    pub(super) fn centroid(&self, subset: &[usize]) -> Point2<f64> {
        let n = subset.len().max(1) as f64;
        let sx: f64 = subset.iter().map(|&k| self.px[k]).sum();
        let sy: f64 = subset.iter().map(|&k| self.py[k]).sum();
        Point2::new(sx / n, sy / n)
    }

    /// Whether the subset's photo points span an area, not a line or a blob.
    pub(super) fn well_spread(&self, subset: &[usize], thr: f64) -> bool {
        let c = self.centroid(subset);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for &k in subset {
            let (dx, dy) = (self.px[k] - c.x, self.py[k] - c.y);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        let n = subset.len().max(1) as f64;
        let (sxx, sxy, syy) = (sxx / n, sxy / n, syy / n);
        // Eigenvalues of the 2×2 covariance.
        let mean = 0.5 * (sxx + syy);
        let dev = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
        let minor_sd = (mean - dev).max(0.0).sqrt();
        let major_sd = (mean + dev).sqrt();
        minor_sd >= MIN_SPREAD_THRESHOLDS * thr && minor_sd >= MIN_SPREAD_ASPECT * major_sd
    }
}

/// Local geometry of a homography at one photo point, from its Jacobian.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HomographyShape {
    /// Geometric-mean scale √(s₁·s₂) of the Jacobian's singular values: map pixels per photo
    /// pixel (1 when the photo is at the map's ground sampling distance).
    pub scale: f64,
    /// s₁ / s₂ ≥ 1: 1 for a similarity, larger for shear or anisotropic stretch
    /// (`+∞` for a singular Jacobian).
    pub anisotropy: f64,
    /// Angle, degrees in [−180, 180], of the rotation closest (Frobenius norm) to the
    /// Jacobian — the rotation factor of its polar decomposition when not reflected.
    /// Measured from +x towards +y in the pixel frame (x right, y **down**), i.e. positive
    /// means the photo content appears turned **clockwise on screen** in the map. For a
    /// reflected Jacobian the closest proper rotation is reported, and 0 when that is
    /// ambiguous (a pure mirror).
    pub rotation_deg: f64,
    /// The Jacobian's determinant is negative: the photo is mirrored in the map.
    pub reflected: bool,
    /// Strength of the projective part: the relative change of the projective denominator
    /// over [`PERSPECTIVE_REFERENCE_PX`] photo pixels, `|(h31, h32)| · 1000 / |w(at)|`.
    /// 0 for affine maps; local scale changes by roughly this fraction across 1000 px.
    pub perspective: f64,
}

/// Decomposes the local affine part (Jacobian) of `h` at photo point `at`.
///
/// Uses the closed-form 2×2 SVD: splitting `J = [[a, b], [c, d]]` into its conformal part
/// `(a+d, c−b)/2` and anti-conformal part `(a−d, c+b)/2` with norms `E`, `F` gives singular
/// values `E + F` and `|E − F|` and the closest rotation angle `atan2(c − b, a + d)`.
/// Fields are not finite where the Jacobian is not (see [`Homography::jacobian`]).
pub fn shape_at(h: &Homography, at: Point2<f64>) -> HomographyShape {
    let j = h.jacobian(at);
    let (a, b, c, d) = (j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]);
    let conformal = 0.5 * (a + d).hypot(c - b);
    let anti = 0.5 * (a - d).hypot(c + b);
    let s1 = conformal + anti;
    let s2 = (conformal - anti).abs();
    let det = a * d - b * c;
    let m = h.matrix();
    let w = m[(2, 0)] * at.x + m[(2, 1)] * at.y + m[(2, 2)];
    HomographyShape {
        scale: det.abs().sqrt(),
        anisotropy: s1 / s2,
        rotation_deg: (c - b).atan2(a + d).to_degrees(),
        reflected: det < 0.0,
        perspective: m[(2, 0)].hypot(m[(2, 1)]) * PERSPECTIVE_REFERENCE_PX / w.abs(),
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Point2};

    use super::super::test_support::*;
    use super::*;

    #[test]
    fn shape_of_similarities_and_reflections() {
        let origin = Point2::new(0.0, 0.0);
        let sim = true_homography(1.3, 30.0, (0.0, 0.0), (0.0, 0.0));
        let shape = shape_at(&sim, Point2::new(200.0, 100.0));
        assert!((shape.scale - 1.3).abs() < 1e-12);
        assert!((shape.anisotropy - 1.0).abs() < 1e-12);
        // +30: the photo's x axis points 30° below the map's x axis, i.e. clockwise on screen.
        assert!((shape.rotation_deg - 30.0).abs() < 1e-9);
        assert!(!shape.reflected && shape.perspective == 0.0);
        let ccw = true_homography(1.0, -120.0, (0.0, 0.0), (0.0, 0.0));
        assert!((shape_at(&ccw, origin).rotation_deg + 120.0).abs() < 1e-9);

        let mirror = Homography::new(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0));
        let shape = shape_at(&mirror, origin);
        assert!(shape.reflected && (shape.scale - 1.0).abs() < 1e-12);
        assert_eq!(shape.rotation_deg, 0.0);
    }

    #[test]
    fn shape_of_stretch_shear_and_perspective() {
        let origin = Point2::new(0.0, 0.0);
        let stretch = Homography::new(Matrix3::new(2.0, 0.0, 5.0, 0.0, 0.5, 7.0, 0.0, 0.0, 1.0));
        let shape = shape_at(&stretch, origin);
        assert!((shape.scale - 1.0).abs() < 1e-12);
        assert!((shape.anisotropy - 4.0).abs() < 1e-12);
        assert!(shape.rotation_deg.abs() < 1e-12);

        // Shear [[1, k], [0, 1]]: singular values √(1 + k²/4) ± k/2.
        let k = 0.5;
        let shear = Homography::new(Matrix3::new(1.0, k, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0));
        let shape = shape_at(&shear, origin);
        let (s1, s2) = (
            (1.0 + k * k / 4.0).sqrt() + k / 2.0,
            (1.0 + k * k / 4.0).sqrt() - k / 2.0,
        );
        assert!((shape.anisotropy - s1 / s2).abs() < 1e-12);
        assert!((shape.scale - 1.0).abs() < 1e-12);
        assert!((shape.rotation_deg - (-k).atan2(2.0).to_degrees()).abs() < 1e-12);
        assert!(!shape.reflected);

        let tilt = true_homography(1.0, 0.0, (3e-5, 4e-5), (0.0, 0.0));
        let centre = Point2::new(PHOTO_W / 2.0, PHOTO_H / 2.0);
        assert!((shape_at(&tilt, centre).perspective - 0.05).abs() < 1e-9);
        // Undefined everywhere, but no panic.
        assert!(shape_at(&Homography::new(Matrix3::zeros()), origin)
            .scale
            .is_nan());
    }
}
