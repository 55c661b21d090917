//! Least-squares estimators: normalised DLT (plain and weighted) and the affine fit.

use nalgebra::{Matrix2, Matrix3, Point2, SMatrix, SymmetricEigen};

use super::homography::{transfer_errors, Homography, PointPair};
use super::ransac::HomographyFit;
use super::sample::Data;

/// Second-smallest over largest singular value of the conditioned DLT system below which the
/// point configuration is taken as degenerate (collinear points, three of four collinear…).
const DLT_RANK_TOLERANCE: f64 = 1e-6;

/// Cap on the 9×9 eigen-solver's sweeps (it needs a few dozen); 0 would mean unbounded.
const EIGEN_MAX_ITERATIONS: usize = 1000;

/// Fits a homography to all pairs by the normalised direct linear transform (Hartley
/// normalisation of both point sets; the null vector of the 2n×9 system `A·h = 0` is found
/// as the eigenvector of the smallest eigenvalue of the 9×9 `AᵀA`, i.e. A's last right
/// singular vector), minimising the algebraic error with equal weights.
///
/// Pairs with non-finite coordinates are skipped. `None` for fewer than 4 usable pairs,
/// degenerate configurations (all or three of four points collinear, coincident points) or a
/// singular result.
pub fn fit_dlt(pairs: &[PointPair]) -> Option<Homography> {
    let rows: Vec<_> = pairs
        .iter()
        .filter(|p| p.coords_finite())
        .map(|p| (p.photo, p.map, 1.0))
        .collect();
    dlt(&rows)
}

/// Like [`fit_dlt`], but each pair's equations are weighted by its [`PointPair::weight`];
/// pairs with a non-positive or non-finite weight are skipped.
pub fn fit_dlt_weighted(pairs: &[PointPair]) -> Option<Homography> {
    let rows: Vec<_> = pairs
        .iter()
        .filter(|p| p.coords_finite() && p.weight.is_finite() && p.weight > 0.0)
        .map(|p| (p.photo, p.map, p.weight))
        .collect();
    dlt(&rows)
}

/// Least-squares affine map (6 degrees of freedom) through all pairs, as a homography with
/// no projective part. With few or noisy inliers a full homography overfits its perspective
/// terms; a near-nadir view is affine to well under a pixel. `None` for fewer than 3 usable
/// pairs or collinear photo points.
pub fn fit_affine(pairs: &[PointPair]) -> Option<Homography> {
    let pts: Vec<_> = pairs.iter().filter(|p| p.coords_finite()).collect();
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let (cx, cy) = pts.iter().fold((0.0, 0.0), |(x, y), p| {
        (x + p.photo.x / n, y + p.photo.y / n)
    });
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.map.x / n, y + p.map.y / n));
    // Centred normal equations: [sxx sxy; sxy syy] [a b]^T = [sxu syu]^T per output axis.
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    let (mut sxu, mut syu, mut sxv, mut syv) = (0.0, 0.0, 0.0, 0.0);
    for p in &pts {
        let (x, y) = (p.photo.x - cx, p.photo.y - cy);
        let (u, v) = (p.map.x - mx, p.map.y - my);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxu += x * u;
        syu += y * u;
        sxv += x * v;
        syv += y * v;
    }
    let m = Matrix2::new(sxx, sxy, sxy, syy);
    if m.determinant().abs() <= 1e-9 * (sxx * syy).max(f64::MIN_POSITIVE) {
        return None;
    }
    let inv = m.try_inverse()?;
    let (a, b) = {
        let r = inv * nalgebra::Vector2::new(sxu, syu);
        (r.x, r.y)
    };
    let (c, d) = {
        let r = inv * nalgebra::Vector2::new(sxv, syv);
        (r.x, r.y)
    };
    let h = Matrix3::new(
        a,
        b,
        mx - a * cx - b * cy,
        c,
        d,
        my - c * cx - d * cy,
        0.0,
        0.0,
        1.0,
    );
    h.iter().all(|v| v.is_finite()).then(|| Homography::new(h))
}

/// Replaces a fit's model by the affine map through its inliers, re-collecting the pairs
/// within `threshold_px` twice so the inlier set matches the new model. `None` when the
/// affine fit fails or keeps fewer than 3 pairs.
pub fn refit_affine(
    pairs: &[PointPair],
    fit: &HomographyFit,
    threshold_px: f64,
) -> Option<HomographyFit> {
    let mut inliers = fit.inliers.clone();
    let mut model = fit.homography;
    for _ in 0..2 {
        let chosen: Vec<PointPair> = inliers.iter().map(|&i| pairs[i]).collect();
        model = fit_affine(&chosen)?;
        let errors = transfer_errors(&model, pairs);
        inliers = (0..pairs.len())
            .filter(|&i| errors[i] <= threshold_px)
            .collect();
        if inliers.len() < 3 {
            return None;
        }
    }
    let errors = transfer_errors(&model, pairs);
    let rms =
        (inliers.iter().map(|&i| errors[i].powi(2)).sum::<f64>() / inliers.len() as f64).sqrt();
    Some(HomographyFit {
        homography: model,
        inliers,
        rms_residual_px: rms,
        iterations: fit.iterations,
    })
}

/// Hartley conditioning: moves the centroid to the origin and scales the mean distance to
/// √2. Returns `(cx, cy, s)`, `None` when all points coincide.
fn conditioning(points: impl Iterator<Item = Point2<f64>> + Clone) -> Option<(f64, f64, f64)> {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for p in points.clone() {
        sx += p.x;
        sy += p.y;
        n += 1.0;
    }
    let (cx, cy) = (sx / n, sy / n);
    let mean = points.map(|p| (p.x - cx).hypot(p.y - cy)).sum::<f64>() / n;
    let s = std::f64::consts::SQRT_2 / mean;
    // Overflowing coordinates (|x| ~ 1e300) must not slip through as a zero scale.
    (mean.is_finite() && mean > 0.0 && s.is_finite() && s > 0.0).then_some((cx, cy, s))
}

/// Normalised DLT on finite `(photo, map, weight)` triples.
fn dlt(rows: &[(Point2<f64>, Point2<f64>, f64)]) -> Option<Homography> {
    let n = rows.len();
    if n < 4 {
        return None;
    }
    let (pcx, pcy, ps) = conditioning(rows.iter().map(|r| r.0))?;
    let (mcx, mcy, ms) = conditioning(rows.iter().map(|r| r.1))?;
    // Normal matrix AᵀA of the 2n×9 DLT system, upper triangle: its eigenvector of the
    // smallest eigenvalue is A's right singular vector of the smallest singular value.
    // Accumulating 9×9 instead of decomposing 2n×9 is ~30× faster for thousands of pairs,
    // and after conditioning the squared condition number still leaves ~1e-12 accuracy.
    let mut gram = [[0.0f64; 9]; 9];
    for (p, q, w) in rows {
        let (x, y) = ((p.x - pcx) * ps, (p.y - pcy) * ps);
        let (u, v) = ((q.x - mcx) * ms, (q.y - mcy) * ms);
        let r0 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        let r1 = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
        for i in 0..9 {
            for j in i..9 {
                gram[i][j] += w * (r0[i] * r0[j] + r1[i] * r1[j]);
            }
        }
    }
    let normal = SMatrix::<f64, 9, 9>::from_fn(|i, j| gram[i.min(j)][i.max(j)]);
    if !normal.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eigen = SymmetricEigen::try_new(normal, f64::EPSILON, EIGEN_MAX_ITERATIONS)?;
    let values = &eigen.eigenvalues;
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]));
    let (smallest, second, largest) = (order[0], order[1], order[8]);
    // Eigenvalues are squared singular values, so the tolerance is squared too.
    if values[second].is_nan() || values[second] <= DLT_RANK_TOLERANCE.powi(2) * values[largest] {
        return None;
    }
    let h = eigen.eigenvectors.column(smallest);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    // ‖hn‖ = 1, so a tiny determinant means a (nearly) rank-deficient transform.
    let det = hn.determinant().abs();
    if det.is_nan() || det <= 1e-12 {
        return None;
    }
    let t_photo = Matrix3::new(ps, 0.0, -ps * pcx, 0.0, ps, -ps * pcy, 0.0, 0.0, 1.0);
    let t_map_inv = Matrix3::new(1.0 / ms, 0.0, mcx, 0.0, 1.0 / ms, mcy, 0.0, 0.0, 1.0);
    let mut m = t_map_inv * hn * t_photo;
    // The null vector's sign is arbitrary: orient so that most fitted points are in front.
    let in_front = rows
        .iter()
        .filter(|(p, _, _)| m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)] > 0.0)
        .count();
    if 2 * in_front < n {
        m = -m;
    }
    let h = Homography::new(m);
    h.0.iter().all(|v| v.is_finite()).then_some(h)
}

impl Data {
    /// Unweighted DLT on a subset of entries.
    pub(super) fn fit(&self, subset: &[usize]) -> Option<Homography> {
        let rows: Vec<_> = subset
            .iter()
            .map(|&k| {
                (
                    Point2::new(self.px[k], self.py[k]),
                    Point2::new(self.qx[k], self.qy[k]),
                    1.0,
                )
            })
            .collect();
        dlt(&rows)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Point2;
    use rand::rngs::SmallRng;
    use rand::SeedableRng;

    use super::super::test_support::*;
    use super::*;

    #[test]
    fn dlt_recovers_homography_from_four_pairs() {
        let h = tilted();
        let corners = [
            Point2::new(0.0, 0.0),
            Point2::new(PHOTO_W, 0.0),
            Point2::new(PHOTO_W, PHOTO_H),
            Point2::new(0.0, PHOTO_H),
        ];
        let fit = fit_dlt(&exact_pairs(&h, &corners)).unwrap();
        assert!(max_deviation(&fit, &h) < 1e-6);
        assert!((fit.matrix() - h.matrix()).norm() < 1e-9 * h.matrix().norm());
    }

    #[test]
    fn dlt_recovers_homography_from_many_pairs_at_large_coordinates() {
        // Map coordinates near 4000–5000 px: without conditioning the system is ill-posed.
        let h = true_homography(0.8, -35.0, (-3e-5, 4e-5), (4500.0, 4300.0));
        let mut rng = SmallRng::seed_from_u64(1);
        let points: Vec<_> = (0..100).map(|_| photo_point(&mut rng)).collect();
        let pairs = exact_pairs(&h, &points);
        assert!(pairs.iter().all(|p| p.map.x > 3500.0));
        let fit = fit_dlt(&pairs).unwrap();
        assert!(max_deviation(&fit, &h) < 1e-6);
        let errors = transfer_errors(&fit, &pairs);
        assert!(errors.iter().all(|&e| e < 1e-6));
    }

    #[test]
    fn dlt_rejects_degenerate_and_short_inputs() {
        let h = tilted();
        let line: Vec<_> = (0..10)
            .map(|k| Point2::new(10.0 * k as f64, 5.0 + 3.0 * k as f64))
            .collect();
        assert!(fit_dlt(&exact_pairs(&h, &line)).is_none());
        let three_collinear = [
            Point2::new(0.0, 0.0),
            Point2::new(100.0, 100.0),
            Point2::new(200.0, 200.0),
            Point2::new(0.0, 300.0),
        ];
        assert!(fit_dlt(&exact_pairs(&h, &three_collinear)).is_none());
        let square = [
            Point2::new(0.0, 0.0),
            Point2::new(100.0, 0.0),
            Point2::new(100.0, 100.0),
        ];
        assert!(fit_dlt(&exact_pairs(&h, &square)).is_none());
        assert!(fit_dlt(&[]).is_none());
        let same = [Point2::new(5.0, 5.0); 6];
        assert!(fit_dlt(&exact_pairs(&h, &same)).is_none());
    }

    #[test]
    fn dlt_skips_non_finite_and_zero_weight_pairs() {
        let h = tilted();
        let mut rng = SmallRng::seed_from_u64(2);
        let points: Vec<_> = (0..6).map(|_| photo_point(&mut rng)).collect();
        let mut pairs = exact_pairs(&h, &points);
        pairs.push(PointPair::new(
            Point2::new(f64::NAN, 1.0),
            Point2::new(1.0, 1.0),
            1.0,
        ));
        pairs.push(PointPair::new(
            Point2::new(1.0, 1.0),
            Point2::new(f64::INFINITY, 1.0),
            1.0,
        ));
        assert!(max_deviation(&fit_dlt(&pairs).unwrap(), &h) < 1e-6);
        // A gross outlier with zero weight does not disturb the weighted fit.
        pairs.push(PointPair::new(
            Point2::new(300.0, 300.0),
            Point2::new(0.0, 0.0),
            0.0,
        ));
        assert!(max_deviation(&fit_dlt_weighted(&pairs).unwrap(), &h) < 1e-6);
        assert!(max_deviation(&fit_dlt(&pairs).unwrap(), &h) > 1.0);
        // Overflowing coordinates or weights give no fit rather than a hang or a panic.
        pairs.push(PointPair::new(
            Point2::new(1e300, 1e300),
            Point2::new(-1e300, 0.0),
            1e300,
        ));
        assert!(fit_dlt(&pairs).is_none());
        assert!(fit_dlt_weighted(&pairs).is_none());
    }

    #[test]
    fn affine_fit_recovers_affine_map() {
        let h = Matrix3::new(1.1, 0.2, 30.0, -0.15, 0.95, -12.0, 0.0, 0.0, 1.0);
        let truth = Homography::new(h);
        let pairs: Vec<PointPair> = (0..20)
            .map(|i| {
                let p = Point2::new(f64::from(i * 37 % 500), f64::from(i * 53 % 400));
                PointPair::new(p, truth.apply(p).unwrap(), 1.0)
            })
            .collect();
        let fit = fit_affine(&pairs).unwrap();
        assert!((fit.matrix() - h).norm() < 1e-9);
        let line: Vec<PointPair> = (0..5)
            .map(|i| PointPair::new(Point2::new(f64::from(i), 0.0), Point2::new(0.0, 0.0), 1.0))
            .collect();
        assert!(fit_affine(&line).is_none());
    }
}
