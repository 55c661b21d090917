//! The consensus loop: similarity hypotheses from minimal samples, MSAC scoring, local
//! optimisation of each new best, adaptive stopping and the final support checks.

use rand::rngs::SmallRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::homography::{Homography, PointPair};
use super::sample::{Data, Similarity};
use super::shape::{shape_at, Bounds};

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

#[cfg(test)]
mod tests {
    use nalgebra::Point2;
    use rand::Rng;

    use super::super::test_support::*;
    use super::*;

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
}
