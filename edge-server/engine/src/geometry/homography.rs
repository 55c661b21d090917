//! The model: point pairs in, a projective transform photo -> map, and its application.

use nalgebra::{Matrix2, Matrix3, Point2};

/// One putative correspondence between the normalised photo and the map mosaic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    /// Keypoint in normalised-photo pixels.
    pub photo: Point2<f64>,
    /// Matched keypoint in map-mosaic pixels.
    pub map: Point2<f64>,
    /// Matcher score, higher is better. [`ransac_homography`](super::ransac_homography) samples high scores first;
    /// [`fit_dlt_weighted`](super::fit_dlt_weighted) uses it as a least-squares weight.
    pub weight: f64,
}

impl PointPair {
    /// A pair with the given matcher score.
    pub fn new(photo: Point2<f64>, map: Point2<f64>, weight: f64) -> Self {
        Self { photo, map, weight }
    }

    pub(super) fn coords_finite(&self) -> bool {
        self.photo.x.is_finite()
            && self.photo.y.is_finite()
            && self.map.x.is_finite()
            && self.map.y.is_finite()
    }
}

/// A plane projective transform from normalised-photo pixels to map pixels.
///
/// The overall scale is irrelevant and normalised away, but the *sign* is kept: points whose
/// projective denominator `h31·x + h32·y + h33` is not positive lie beyond the horizon
/// ("behind the camera") and [`Homography::apply`] refuses them. [`fit_dlt`](super::fit_dlt) orients its
/// result so that the fitted points are in front.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub(super) Matrix3<f64>);

impl Homography {
    /// Wraps a matrix (row-major action on column vectors `(x, y, 1)`), scaled by a positive
    /// factor so that `|h33| = 1`, or to unit Frobenius norm when `h33` is negligible.
    pub fn new(matrix: Matrix3<f64>) -> Self {
        let norm = matrix.norm();
        let h33 = matrix[(2, 2)].abs();
        let scale = if h33 > 1e-12 * norm { h33 } else { norm };
        if scale > 0.0 && scale.is_finite() {
            Self(matrix / scale)
        } else {
            Self(matrix)
        }
    }

    /// The identity transform.
    pub fn identity() -> Self {
        Self(Matrix3::identity())
    }

    /// The normalised matrix.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.0
    }

    /// Maps a photo point into the map; `None` when the point is not finite, maps to
    /// infinity or lies behind the horizon (non-positive denominator).
    pub fn apply(&self, p: Point2<f64>) -> Option<Point2<f64>> {
        let m = &self.0;
        let w = m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)];
        // Relative tolerance: a denominator at rounding-noise level means "at infinity".
        let tol = 8.0
            * f64::EPSILON
            * ((m[(2, 0)] * p.x).abs() + (m[(2, 1)] * p.y).abs() + m[(2, 2)].abs());
        if w.is_nan() || w <= tol {
            return None;
        }
        let u = (m[(0, 0)] * p.x + m[(0, 1)] * p.y + m[(0, 2)]) / w;
        let v = (m[(1, 0)] * p.x + m[(1, 1)] * p.y + m[(1, 2)]) / w;
        (u.is_finite() && v.is_finite()).then(|| Point2::new(u, v))
    }

    /// The map → photo transform; `None` when the matrix is singular or not finite.
    pub fn inverse(&self) -> Option<Homography> {
        let inv = self.0.try_inverse()?;
        // A positive rescale keeps the orientation: H⁻¹ maps fronted points to fronted ones.
        let h = Homography::new(inv);
        h.0.iter().all(|v| v.is_finite()).then_some(h)
    }

    /// The 2×2 Jacobian ∂(map)/∂(photo) at a photo point: the local affine part of the
    /// transform. Columns are the images of the photo's x and y unit steps. Entries are not
    /// finite where the denominator vanishes; meaningful only where [`Homography::apply`]
    /// succeeds.
    pub fn jacobian(&self, at: Point2<f64>) -> Matrix2<f64> {
        let m = &self.0;
        let w = m[(2, 0)] * at.x + m[(2, 1)] * at.y + m[(2, 2)];
        let u = (m[(0, 0)] * at.x + m[(0, 1)] * at.y + m[(0, 2)]) / w;
        let v = (m[(1, 0)] * at.x + m[(1, 1)] * at.y + m[(1, 2)]) / w;
        Matrix2::new(
            (m[(0, 0)] - u * m[(2, 0)]) / w,
            (m[(0, 1)] - u * m[(2, 1)]) / w,
            (m[(1, 0)] - v * m[(2, 0)]) / w,
            (m[(1, 1)] - v * m[(2, 1)]) / w,
        )
    }

    /// Squared transfer error of one pair, `+∞` when the photo point cannot be mapped.
    pub(super) fn transfer_error_sq(&self, px: f64, py: f64, qx: f64, qy: f64) -> f64 {
        let m = &self.0;
        let w = m[(2, 0)] * px + m[(2, 1)] * py + m[(2, 2)];
        if w.is_nan() || w <= 0.0 {
            return f64::INFINITY;
        }
        let ex = (m[(0, 0)] * px + m[(0, 1)] * py + m[(0, 2)]) / w - qx;
        let ey = (m[(1, 0)] * px + m[(1, 1)] * py + m[(1, 2)]) / w - qy;
        let e2 = ex * ex + ey * ey;
        if e2.is_nan() {
            f64::INFINITY
        } else {
            e2
        }
    }
}

/// Transfer errors `|H(photo) − map|` in map pixels, one per pair; `+∞` for pairs that
/// cannot be mapped (non-finite coordinates, beyond the horizon).
pub fn transfer_errors(h: &Homography, pairs: &[PointPair]) -> Vec<f64> {
    pairs
        .iter()
        .map(|p| match h.apply(p.photo) {
            Some(q) if p.map.x.is_finite() && p.map.y.is_finite() => (q - p.map).norm(),
            _ => f64::INFINITY,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::Point2;

    use super::super::test_support::*;
    use super::*;

    #[test]
    fn apply_inverse_and_jacobian_are_consistent() {
        let h = tilted();
        let inv = h.inverse().unwrap();
        let p = Point2::new(123.0, 456.0);
        let q = h.apply(p).unwrap();
        assert!((inv.apply(q).unwrap() - p).norm() < 1e-9);
        let j = h.jacobian(p);
        let step = 1e-3;
        let dx = (h.apply(Point2::new(p.x + step, p.y)).unwrap() - q) / step;
        let dy = (h.apply(Point2::new(p.x, p.y + step)).unwrap() - q) / step;
        assert!((j.column(0) - dx).norm() < 1e-5 && (j.column(1) - dy).norm() < 1e-5);

        assert!(h.apply(Point2::new(f64::NAN, 0.0)).is_none());
        // The horizon of a strong tilt: w = 1 − x/100 vanishes at x = 100.
        let tilt = Homography::new(Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.01, 0.0, 1.0));
        assert!(tilt.apply(Point2::new(100.0, 0.0)).is_none());
        assert!(tilt.apply(Point2::new(150.0, 0.0)).is_none());
        assert!(tilt.apply(Point2::new(50.0, 0.0)).is_some());
        assert!(Homography::new(Matrix3::zeros()).inverse().is_none());
        assert!(Homography::new(Matrix3::from_element(f64::NAN))
            .inverse()
            .is_none());
    }
}
