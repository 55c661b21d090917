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

use nalgebra::{Matrix2, Matrix3, Point2, SMatrix, SymmetricEigen};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Photo extent (pixels) over which [`HomographyShape::perspective`] is measured.
pub const PERSPECTIVE_REFERENCE_PX: f64 = 1000.0;

/// Second-smallest over largest singular value of the conditioned DLT system below which the
/// point configuration is taken as degenerate (collinear points, three of four collinear…).
const DLT_RANK_TOLERANCE: f64 = 1e-6;

/// Cap on the 9×9 eigen-solver's sweeps (it needs a few dozen); 0 would mean unbounded.
const EIGEN_MAX_ITERATIONS: usize = 1000;

/// Similarity hypotheses are scored with this multiple of the threshold: a similarity
/// cannot follow the perspective part, and uniform outliers are so sparse in map space that
/// the wider band costs almost nothing in false support.
const HYPOTHESIS_THRESHOLD_FACTOR: f64 = 2.0;

/// Local optimisation starts collecting inliers at this multiple of the threshold and
/// shrinks linearly to the threshold, so support can grow beyond a similarity's reach.
const LO_START_FACTOR: f64 = 3.0;

/// Refits over which the LO threshold shrinks from its start to the final threshold.
const LO_SHRINK_STEPS: usize = 3;

/// Upper bound on LO refits; the loop normally stops earlier, once the inlier set is stable.
const LO_MAX_STEPS: usize = 8;

/// Fewer inliers than this give a homography (8 degrees of freedom) too little redundancy
/// to be worth refitting.
const LO_MIN_INLIERS: usize = 8;

/// Samples whose two photo points are closer than this many thresholds give similarities
/// whose scale and rotation are dominated by keypoint noise.
const MIN_SAMPLE_SPAN_THRESHOLDS: f64 = 5.0;

/// The final inliers' photo points must spread, along their thinnest direction, by at least
/// this many thresholds (standard deviation); otherwise the homography is extrapolated
/// from a blob and is rejected.
const MIN_SPREAD_THRESHOLDS: f64 = 3.0;

/// Minimum ratio of the thinnest to the widest standard deviation of the final inliers'
/// photo points: nearly collinear support leaves the perspective part unconstrained.
const MIN_SPREAD_ASPECT: f64 = 0.05;

/// With informative weights, sampling starts among this many best-weighted pairs and the
/// pool grows (PROSAC-like) to all pairs by the iteration limit.
const PROSAC_MIN_POOL: usize = 16;

/// Similarity hypotheses are scored in chunks of this many pairs, abandoning the hypothesis
/// as soon as its cost exceeds the best so far.
const SCORE_CHUNK: usize = 128;

/// One putative correspondence between the normalised photo and the map mosaic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    /// Keypoint in normalised-photo pixels.
    pub photo: Point2<f64>,
    /// Matched keypoint in map-mosaic pixels.
    pub map: Point2<f64>,
    /// Matcher score, higher is better. [`ransac_homography`] samples high scores first;
    /// [`fit_dlt_weighted`] uses it as a least-squares weight.
    pub weight: f64,
}

impl PointPair {
    /// A pair with the given matcher score.
    pub fn new(photo: Point2<f64>, map: Point2<f64>, weight: f64) -> Self {
        Self { photo, map, weight }
    }

    fn coords_finite(&self) -> bool {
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
/// ("behind the camera") and [`Homography::apply`] refuses them. [`fit_dlt`] orients its
/// result so that the fitted points are in front.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(Matrix3<f64>);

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
    fn transfer_error_sq(&self, px: f64, py: f64, qx: f64, qy: f64) -> f64 {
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

/// Settings of [`ransac_homography`]. The defaults (4 px, 4000 samples, 0.999, 12 inliers,
/// scale 0.65–1.5, ±50°) suit a photo normalised to the map's heading and GSD.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RansacParams {
    /// Inlier threshold on the transfer error, map pixels.
    pub threshold_px: f64,
    /// Hard cap on the number of samples drawn.
    pub max_iterations: usize,
    /// Probability of having drawn at least one all-inlier sample before stopping early;
    /// `1.0` disables the early stop.
    pub confidence: f64,
    /// Fewer final inliers than this is no fit.
    pub min_inliers: usize,
    /// Admissible photo → map scale `(min, max)`; samples outside are rejected unscored.
    pub scale_range: (f64, f64),
    /// Admissible absolute rotation, degrees, of the photo in the map.
    pub max_rotation_deg: f64,
    /// Seed of the sampler: equal inputs and seeds give equal results.
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            threshold_px: 4.0,
            max_iterations: 4000,
            confidence: 0.999,
            min_inliers: 12,
            scale_range: (0.65, 1.5),
            max_rotation_deg: 50.0,
            seed: 0x5eed,
        }
    }
}

impl RansacParams {
    fn is_valid(&self) -> bool {
        let (lo, hi) = self.scale_range;
        self.threshold_px.is_finite()
            && self.threshold_px > 0.0
            && self.confidence > 0.0
            && self.confidence <= 1.0
            && lo >= 0.0
            && hi >= lo
            && self.max_rotation_deg >= 0.0
            && self.max_iterations > 0
    }
}

/// Result of [`ransac_homography`].
#[derive(Debug, Clone, PartialEq)]
pub struct HomographyFit {
    /// The homography, refitted by DLT on `inliers` (which are exactly the pairs within the
    /// threshold of it); the best similarity when fewer than 8 pairs agree.
    pub homography: Homography,
    /// Indices into the input slice of the pairs within the threshold, ascending.
    pub inliers: Vec<usize>,
    /// Root-mean-square transfer error of the inliers, map pixels.
    pub rms_residual_px: f64,
    /// Samples drawn before stopping.
    pub iterations: usize,
}

/// Robustly estimates the photo → map homography.
///
/// Hypotheses are similarities from 2-point samples, drawn best-weight first (PROSAC-like
/// growing pool) unless all weights are equal. Samples whose scale or rotation fall outside
/// `scale_range` / `max_rotation_deg` are discarded before scoring. Hypotheses are scored by
/// the MSAC truncated quadratic cost; each new best one is locally optimised (iterated DLT
/// refits with a shrinking threshold until the inlier set is stable) and the number of
/// samples adapts to the best inlier ratio at `confidence`.
///
/// `None` when parameters are invalid, fewer than `min_inliers` (or 4) pairs agree, or the
/// agreeing photo points are degenerate (nearly collinear, or clustered within a few
/// thresholds) so that the homography would be an extrapolation. Pairs with non-finite
/// coordinates are ignored.
pub fn ransac_homography(pairs: &[PointPair], params: &RansacParams) -> Option<HomographyFit> {
    if !params.is_valid() {
        return None;
    }
    let data = Data::new(pairs);
    let n = data.len();
    let min_inliers = params.min_inliers.max(4);
    if n < min_inliers {
        return None;
    }
    let thr = params.threshold_px;
    let bounds = Bounds::new(params);
    let hyp_thr2 = (HYPOTHESIS_THRESHOLD_FACTOR * thr).powi(2);
    let min_span2 = (MIN_SAMPLE_SPAN_THRESHOLDS * thr).powi(2);
    let mut rng = SmallRng::seed_from_u64(params.seed);

    let mut best_hyp_cost = f64::INFINITY;
    let mut best: Option<Candidate> = None;
    let mut needed = params.max_iterations;
    let mut iterations = 0;
    while iterations < needed {
        iterations += 1;
        let (i, j) = data.sample(iterations, params.max_iterations, &mut rng);
        let Some(sim) = Similarity::from_sample(&data, i, j, min_span2) else {
            continue;
        };
        if !bounds.accepts_similarity(&sim) {
            continue;
        }
        let cost = data.similarity_cost(&sim, hyp_thr2, best_hyp_cost);
        if cost >= best_hyp_cost {
            continue;
        }
        best_hyp_cost = cost;
        let candidate = local_optimise(&data, sim.homography(), thr, &bounds);
        if best.as_ref().is_none_or(|b| candidate.cost < b.cost) {
            needed = adaptive_iterations(candidate.inliers.len(), n, params).max(iterations);
            best = Some(candidate);
        }
    }

    let best = best?;
    if best.inliers.len() < min_inliers || !data.well_spread(&best.inliers, thr) {
        return None;
    }
    let sum_sq: f64 = best
        .inliers
        .iter()
        .map(|&k| data.error_sq(&best.homography, k))
        .sum();
    let mut inliers: Vec<usize> = best.inliers.iter().map(|&k| data.index[k]).collect();
    inliers.sort_unstable();
    Some(HomographyFit {
        homography: best.homography,
        rms_residual_px: (sum_sq / best.inliers.len() as f64).sqrt(),
        inliers,
        iterations,
    })
}

/// Samples needed to draw an all-inlier 2-point sample with the requested confidence.
fn adaptive_iterations(inliers: usize, n: usize, params: &RansacParams) -> usize {
    if params.confidence >= 1.0 {
        return params.max_iterations;
    }
    let ratio = inliers as f64 / n as f64;
    let p_good = ratio * ratio;
    if p_good >= 1.0 {
        return 1;
    }
    let k = (1.0 - params.confidence).ln() / (-p_good).ln_1p();
    if k.is_finite() {
        // Saturating float → int cast; k ≥ 0 since both logarithms are negative.
        (k.ceil() as usize).min(params.max_iterations)
    } else {
        params.max_iterations
    }
}

/// A hypothesis after local optimisation; `inliers` index into [`Data`].
struct Candidate {
    homography: Homography,
    inliers: Vec<usize>,
    cost: f64,
}

/// LO step: refit by DLT on the inliers, re-collect with a threshold shrinking from
/// `LO_START_FACTOR·thr` to `thr`, and repeat until the inlier set is stable. Returns the
/// model with the lowest MSAC cost at `thr` met on the way (the start model included).
fn local_optimise(data: &Data, start: Homography, thr: f64, bounds: &Bounds) -> Candidate {
    let thr2 = thr * thr;
    let (inliers, cost) = data.evaluate(&start, thr2, thr2);
    let mut best = Candidate {
        homography: start,
        inliers,
        cost,
    };
    let (mut support, _) = data.evaluate(&start, (LO_START_FACTOR * thr).powi(2), thr2);
    for step in 1..=LO_MAX_STEPS {
        if support.len() < LO_MIN_INLIERS {
            break;
        }
        let Some(fit) = data.fit(&support) else {
            break;
        };
        if !bounds.accepts_shape(&shape_at(&fit, data.centroid(&support))) {
            break;
        }
        let t = (step as f64 / LO_SHRINK_STEPS as f64).min(1.0);
        let factor = LO_START_FACTOR + (1.0 - LO_START_FACTOR) * t;
        let (next, _) = data.evaluate(&fit, (factor * thr).powi(2), thr2);
        let (inliers, cost) = if t < 1.0 {
            data.evaluate(&fit, thr2, thr2)
        } else {
            // At the final threshold the support *is* the inlier set.
            (next.clone(), data.cost(&fit, thr2))
        };
        if cost < best.cost {
            best = Candidate {
                homography: fit,
                inliers,
                cost,
            };
        }
        let stable = t >= 1.0 && next == support;
        support = next;
        if stable {
            break;
        }
    }
    best
}

/// Admissible hypothesis shapes, precomputed for cheap tests.
struct Bounds {
    scale_min: f64,
    scale_max: f64,
    cos_max_rotation: f64,
    max_rotation_deg: f64,
}

impl Bounds {
    fn new(params: &RansacParams) -> Self {
        let max_rotation_deg = params.max_rotation_deg.min(180.0);
        Self {
            scale_min: params.scale_range.0,
            scale_max: params.scale_range.1,
            cos_max_rotation: max_rotation_deg.to_radians().cos(),
            max_rotation_deg,
        }
    }

    /// Scale and rotation test without square roots of every sample.
    fn accepts_similarity(&self, s: &Similarity) -> bool {
        let scale2 = s.a * s.a + s.b * s.b;
        let admissible = self.scale_min * self.scale_min..=self.scale_max * self.scale_max;
        // cos(rotation) = a / scale.
        admissible.contains(&scale2) && s.a >= self.cos_max_rotation * scale2.sqrt()
    }

    fn accepts_shape(&self, shape: &HomographyShape) -> bool {
        !shape.reflected
            && shape.scale >= self.scale_min
            && shape.scale <= self.scale_max
            && shape.rotation_deg.abs() <= self.max_rotation_deg
    }
}

/// `map = [a −b; b a]·photo + t`: scale √(a²+b²), rotation atan2(b, a).
struct Similarity {
    a: f64,
    b: f64,
    tx: f64,
    ty: f64,
}

impl Similarity {
    /// The similarity through two pairs; `None` if their photo points are too close.
    fn from_sample(data: &Data, i: usize, j: usize, min_span2: f64) -> Option<Self> {
        let (dpx, dpy) = (data.px[j] - data.px[i], data.py[j] - data.py[i]);
        let (dqx, dqy) = (data.qx[j] - data.qx[i], data.qy[j] - data.qy[i]);
        let d2 = dpx * dpx + dpy * dpy;
        if d2.is_nan() || d2 < min_span2 {
            return None;
        }
        let a = (dqx * dpx + dqy * dpy) / d2;
        let b = (dpx * dqy - dpy * dqx) / d2;
        Some(Self {
            a,
            b,
            tx: data.qx[i] - (a * data.px[i] - b * data.py[i]),
            ty: data.qy[i] - (b * data.px[i] + a * data.py[i]),
        })
    }

    fn homography(&self) -> Homography {
        Homography(Matrix3::new(
            self.a, -self.b, self.tx, self.b, self.a, self.ty, 0.0, 0.0, 1.0,
        ))
    }
}

/// The finite pairs as structure-of-arrays (for tight scoring loops), in sampling order.
struct Data {
    px: Vec<f64>,
    py: Vec<f64>,
    qx: Vec<f64>,
    qy: Vec<f64>,
    /// Index of each entry in the caller's slice.
    index: Vec<usize>,
    /// Whether entries are sorted by informative (not all equal) weights.
    prioritised: bool,
}

impl Data {
    fn new(pairs: &[PointPair]) -> Self {
        let mut index: Vec<usize> = (0..pairs.len())
            .filter(|&k| pairs[k].coords_finite())
            .collect();
        // Non-finite scores sort last: they carry no priority information.
        let key = |k: usize| {
            let w = pairs[k].weight;
            if w.is_finite() {
                w
            } else {
                f64::NEG_INFINITY
            }
        };
        let prioritised = index.windows(2).any(|w| key(w[0]) != key(w[1]));
        if prioritised {
            // Stable: ties keep the caller's order, so results are reproducible.
            index.sort_by(|&i, &j| key(j).total_cmp(&key(i)));
        }
        Self {
            px: index.iter().map(|&k| pairs[k].photo.x).collect(),
            py: index.iter().map(|&k| pairs[k].photo.y).collect(),
            qx: index.iter().map(|&k| pairs[k].map.x).collect(),
            qy: index.iter().map(|&k| pairs[k].map.y).collect(),
            index,
            prioritised,
        }
    }

    fn len(&self) -> usize {
        self.index.len()
    }

    /// Two distinct entries from the current sampling pool: the best-weighted prefix that
    /// grows like PROSAC's (size ∝ √iteration) to everything by `growth_end` iterations.
    fn sample(&self, iteration: usize, growth_end: usize, rng: &mut SmallRng) -> (usize, usize) {
        let n = self.len();
        let pool = if self.prioritised {
            let grown = (n as f64 * (iteration as f64 / growth_end as f64).sqrt()).ceil();
            (grown as usize).clamp(PROSAC_MIN_POOL.min(n), n)
        } else {
            n
        };
        let i = rng.random_range(0..pool);
        let mut j = rng.random_range(0..pool - 1);
        if j >= i {
            j += 1;
        }
        (i, j)
    }

    /// MSAC cost of a similarity, abandoned (returning a value ≥ `bail`) once it exceeds
    /// `bail`.
    fn similarity_cost(&self, s: &Similarity, thr2: f64, bail: f64) -> f64 {
        let mut cost = 0.0;
        let n = self.len();
        let mut start = 0;
        while start < n {
            let end = (start + SCORE_CHUNK).min(n);
            for k in start..end {
                let ex = s.a * self.px[k] - s.b * self.py[k] + s.tx - self.qx[k];
                let ey = s.b * self.px[k] + s.a * self.py[k] + s.ty - self.qy[k];
                cost += (ex * ex + ey * ey).min(thr2);
            }
            if cost >= bail {
                return cost;
            }
            start = end;
        }
        cost
    }

    fn error_sq(&self, h: &Homography, k: usize) -> f64 {
        h.transfer_error_sq(self.px[k], self.py[k], self.qx[k], self.qy[k])
    }

    /// Entries within `collect_thr2` and the MSAC cost at `score_thr2`, in one pass.
    fn evaluate(&self, h: &Homography, collect_thr2: f64, score_thr2: f64) -> (Vec<usize>, f64) {
        let mut inliers = Vec::new();
        let mut cost = 0.0;
        for k in 0..self.len() {
            let e2 = self.error_sq(h, k);
            if e2 < collect_thr2 {
                inliers.push(k);
            }
            cost += e2.min(score_thr2);
        }
        (inliers, cost)
    }

    fn cost(&self, h: &Homography, thr2: f64) -> f64 {
        (0..self.len()).map(|k| self.error_sq(h, k).min(thr2)).sum()
    }

    fn fit(&self, subset: &[usize]) -> Option<Homography> {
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

    fn centroid(&self, subset: &[usize]) -> Point2<f64> {
        let n = subset.len().max(1) as f64;
        let sx: f64 = subset.iter().map(|&k| self.px[k]).sum();
        let sy: f64 = subset.iter().map(|&k| self.py[k]).sum();
        Point2::new(sx / n, sy / n)
    }

    /// Whether the subset's photo points span an area, not a line or a blob.
    fn well_spread(&self, subset: &[usize], thr: f64) -> bool {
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
    use super::*;

    const PHOTO_W: f64 = 1000.0;
    const PHOTO_H: f64 = 750.0;
    const MAP_SIZE: f64 = 5000.0;

    /// Similarity (scale, rotation from +x towards +y) about the photo centre, with a
    /// perspective part, placed at `centre` in the map.
    fn true_homography(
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

    fn tilted() -> Homography {
        true_homography(1.1, 20.0, (2e-5, -1.5e-5), (2400.0, 2600.0))
    }

    fn gaussian(rng: &mut SmallRng) -> f64 {
        // Box–Muller; 1 − u keeps the logarithm finite.
        let u: f64 = 1.0 - rng.random::<f64>();
        let v: f64 = rng.random();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn photo_point(rng: &mut SmallRng) -> Point2<f64> {
        Point2::new(
            rng.random_range(0.0..PHOTO_W),
            rng.random_range(0.0..PHOTO_H),
        )
    }

    /// `inliers` noisy correspondences of `h` followed by `outliers` uniform ones, shuffled;
    /// returns the pairs and whether each is a true inlier. Weights are uninformative.
    fn synthetic(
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
    fn max_deviation(a: &Homography, b: &Homography) -> f64 {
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

    fn exact_pairs(h: &Homography, points: &[Point2<f64>]) -> Vec<PointPair> {
        points
            .iter()
            .map(|&p| PointPair::new(p, h.apply(p).unwrap(), 1.0))
            .collect()
    }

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

    #[test]
    fn ransac_recovers_homography_among_nine_percent_inliers() {
        let h = tilted();
        let (pairs, truth) = synthetic(&h, 200, 2000, 0.5, 3);
        let fit = ransac_homography(&pairs, &RansacParams::default()).unwrap();
        assert!(
            max_deviation(&fit.homography, &h) < 1.0,
            "{}",
            max_deviation(&fit.homography, &h)
        );
        let true_found = fit.inliers.iter().filter(|&&k| truth[k]).count();
        let false_found = fit.inliers.len() - true_found;
        assert!(true_found >= 190, "{true_found}");
        assert!(
            (false_found as f64) < 0.01 * fit.inliers.len() as f64,
            "{false_found}"
        );
        assert!(fit.rms_residual_px < 1.0);
        assert!(fit.iterations < RansacParams::default().max_iterations);
    }

    #[test]
    fn ransac_is_deterministic_for_a_seed() {
        let (pairs, _) = synthetic(&tilted(), 100, 1000, 0.5, 4);
        let params = RansacParams::default();
        assert_eq!(
            ransac_homography(&pairs, &params),
            ransac_homography(&pairs, &params)
        );
    }

    #[test]
    fn ransac_finds_nothing_in_pure_outliers() {
        let (pairs, _) = synthetic(&tilted(), 0, 2000, 0.5, 5);
        let params = RansacParams::default();
        match ransac_homography(&pairs, &params) {
            None => {}
            Some(fit) => assert!(fit.inliers.len() < params.min_inliers),
        }
    }

    #[test]
    fn ransac_uses_informative_weights() {
        // 3 % inliers would need ~7700 uniform samples; inliers scored higher are found
        // quickly by the growing pool.
        let h = true_homography(0.9, -40.0, (1e-5, 1e-5), (1500.0, 3000.0));
        let (mut pairs, truth) = synthetic(&h, 90, 2910, 0.5, 6);
        for (p, &good) in pairs.iter_mut().zip(&truth) {
            p.weight = if good {
                0.5 + 0.5 * p.weight
            } else {
                0.7 * p.weight
            };
        }
        let fit = ransac_homography(&pairs, &RansacParams::default()).unwrap();
        assert!(max_deviation(&fit.homography, &h) < 1.0);
        assert!(fit.inliers.iter().all(|&k| truth[k]));
    }

    #[test]
    fn ransac_survives_non_finite_input_and_bad_params() {
        let (mut pairs, _) = synthetic(&tilted(), 100, 300, 0.5, 7);
        pairs.push(PointPair::new(
            Point2::new(f64::NAN, 0.0),
            Point2::new(0.0, f64::NAN),
            f64::NAN,
        ));
        pairs.push(PointPair::new(
            Point2::new(1.0, 2.0),
            Point2::new(3.0, 4.0),
            f64::INFINITY,
        ));
        pairs.push(PointPair::new(
            Point2::new(1e300, -1e300),
            Point2::new(1e300, 1e300),
            1.0,
        ));
        let fit = ransac_homography(&pairs, &RansacParams::default()).unwrap();
        assert!(max_deviation(&fit.homography, &tilted()) < 1.0);
        let nan = RansacParams {
            threshold_px: f64::NAN,
            ..Default::default()
        };
        assert!(ransac_homography(&pairs, &nan).is_none());
        let inverted = RansacParams {
            scale_range: (2.0, 1.0),
            ..Default::default()
        };
        assert!(ransac_homography(&pairs, &inverted).is_none());
        assert!(ransac_homography(&[], &RansacParams::default()).is_none());
    }

    #[test]
    fn ransac_rejects_degenerate_support() {
        let h = tilted();
        let params = RansacParams::default();
        let mut rng = SmallRng::seed_from_u64(8);
        // All agreeing matches inside a 10 px blob.
        let blob: Vec<_> = (0..60)
            .map(|_| {
                Point2::new(
                    500.0 + rng.random_range(0.0..10.0),
                    300.0 + rng.random_range(0.0..10.0),
                )
            })
            .collect();
        assert!(ransac_homography(&exact_pairs(&h, &blob), &params).is_none());
        // All agreeing matches along one straight road.
        let road: Vec<_> = (0..60)
            .map(|k| Point2::new(15.0 * k as f64, 100.0 + 5.0 * k as f64))
            .collect();
        assert!(ransac_homography(&exact_pairs(&h, &road), &params).is_none());
    }

    #[test]
    fn ransac_rejects_out_of_bounds_transforms() {
        // Scale 2 is outside the default (0.65, 1.5): every sample is rejected unscored.
        let h = true_homography(2.0, 0.0, (0.0, 0.0), (2500.0, 2500.0));
        let (pairs, _) = synthetic(&h, 200, 0, 0.5, 9);
        assert!(ransac_homography(&pairs, &RansacParams::default()).is_none());
        let wide = RansacParams {
            scale_range: (0.5, 3.0),
            ..Default::default()
        };
        assert!(ransac_homography(&pairs, &wide).is_some());
    }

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

    /// Timing on 3000 pairs at 5 % inliers: `cargo test --release -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_3000_pairs_5_percent() {
        let h = tilted();
        let params = RansacParams::default();
        let runs = 20;
        let mut total = std::time::Duration::ZERO;
        let mut iterations = 0;
        for seed in 0..runs {
            let (pairs, truth) = synthetic(&h, 150, 2850, 0.5, 100 + seed);
            let start = std::time::Instant::now();
            let fit = ransac_homography(&pairs, &RansacParams { seed, ..params });
            total += start.elapsed();
            let fit = fit.unwrap();
            iterations += fit.iterations;
            assert!(fit.inliers.iter().filter(|&&k| truth[k]).count() >= 140);
        }
        println!(
            "ransac_homography, 3000 pairs, 5 % inliers: {:.2} ms mean, {} samples mean",
            total.as_secs_f64() * 1e3 / runs as f64,
            iterations / runs as usize
        );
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
