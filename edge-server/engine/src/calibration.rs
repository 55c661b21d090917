//! The focal length of a photo whose field of view was not given, measured from its matches
//! to the map with its attitude known, and the point below the camera that it places.
//!
//! Seen through the right focal length and the gimbal's pitch and roll, the ground under a
//! photo is the map up to a similarity (heading, scale, shift); through a wrong one, a
//! tilted photo keeps a keystone that no similarity takes out. The altitude does not enter:
//! it only scales the ground, and the similarity's scale absorbs it. So the focal length is
//! the one whose ground fits the map best, weighed against what is known without the match:
//! the focal length the measured scale gives with the reported altitude (whose error, and
//! the nearer canopy's larger scale, it folds in) and a typical drone lens's. A nearly
//! straight-down photo has no keystone to measure and keeps the priors' focal length, which
//! moves its nadir little there. The point below the camera is the ground's origin carried
//! through the similarity, so the altitude's error does not move it along the tilt.
//!
//! Tree tops are seen farther out from below the camera than the map has them, by their
//! height over the camera's: a stand of trees on one side of a tilted photo mimics a
//! keystone. The ground and the canopy are fitted as two layers that share the point below
//! the camera, and neighbouring pairs' residuals (one stand's relief, one stretch of the
//! map's registration) are counted as `CORRELATED_PAIRS` to one.

use nalgebra::{Matrix2, Point2, Vector2};
use wildfix_geo::Attitude;

use crate::camera::{Camera, GroundSlope};

/// Focal lengths tried, as natural logarithms of their ratio to the prior's: ±0.35 (x0.70 to
/// x1.42), in steps of 0.01 — finer than the keystone measures on a 640-px photo.
const LOG_RANGE: f64 = 0.35;
const LOG_STEP: f64 = 0.01;

/// Fewer pairs than this measure no keystone.
const MIN_PAIRS: usize = 8;

/// How many pairs' residuals count as one independent measurement of the keystone. On the
/// hard sets with 25 m trees (docs/BENCHMARKS.md), counted as independent (1) they let the
/// canopy's relief pull a photo's focal length 13% past the truth; 1 in 10, 30 or 100 gave
/// mean errors within 8% of one another over six seeds.
const CORRELATED_PAIRS: f64 = 30.0;

/// Prior knowledge of a focal length: its value and the standard deviation of its natural
/// logarithm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalPrior {
    /// Focal length, photo pixels.
    pub focal_px: f64,
    /// Standard deviation of `ln(focal_px)`.
    pub sigma: f64,
}

impl FocalPrior {
    /// Both priors together (the product of two log-normal densities).
    pub fn and(self, other: Self) -> Self {
        let (wa, wb) = (self.sigma.powi(-2), other.sigma.powi(-2));
        Self {
            focal_px: ((self.focal_px.ln() * wa + other.focal_px.ln() * wb) / (wa + wb)).exp(),
            sigma: (wa + wb).recip().sqrt(),
        }
    }
}

/// A photo's focal length as measured, and where the point below its camera is on the map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Focal length, photo pixels.
    pub focal_px: f64,
    /// The point below the camera, in the pixels the pairs' map points are in.
    pub nadir_map: Point2<f64>,
    /// Root-mean-square residual of the pairs about the fit, map pixels.
    pub rms_px: f64,
}

/// What is known of the photo besides its matches.
#[derive(Debug, Clone, Copy)]
pub struct CameraPose {
    /// The photo's size (its field of view is what is measured).
    pub camera: Camera,
    /// Pitch and roll as reported; the yaw only turns the ground, which the similarity undoes.
    pub attitude: Attitude,
    /// The ground's slope under the photo.
    pub slope: GroundSlope,
}

/// The focal length that makes `pairs` (photo pixel, map pixel in a north-up frame of square
/// pixels, y down) the best fit of the ground `pose` sees, given `prior`; `None` for fewer
/// than `MIN_PAIRS` pairs, pairs no similarity fits (all in one point) or a prior that is
/// not a positive focal length.
pub fn calibrate(
    pose: &CameraPose,
    pairs: &[(Point2<f64>, Point2<f64>)],
    prior: FocalPrior,
) -> Option<Calibration> {
    let FocalPrior {
        focal_px: prior_focal_px,
        sigma: prior_sigma,
    } = prior;
    if pairs.len() < MIN_PAIRS || !(prior_focal_px > 0.0 && prior_sigma > 0.0) {
        return None;
    }
    let steps = (LOG_RANGE / LOG_STEP).round() as i32;
    let (photo, map): (Vec<_>, Vec<_>) = pairs.iter().copied().unzip();
    let fits: Vec<(f64, LayeredFit)> = (-steps..=steps)
        .filter_map(|i| {
            let s = f64::from(i) * LOG_STEP;
            Some((s, fit_at(pose, &photo, &map, prior_focal_px * s.exp())?))
        })
        .collect();
    let least = fits
        .iter()
        .map(|(_, f)| f.rss)
        .fold(f64::INFINITY, f64::min);
    if !least.is_finite() {
        return None;
    }
    // The pairs' own noise (2 coordinates each, 8 + 1 unknowns) puts the residual on the
    // prior's scale: a keystone that costs less than the noise does not move the focal length.
    let dof = (2 * pairs.len()).saturating_sub(9).max(1) as f64;
    let noise = (CORRELATED_PAIRS * least / dof).max(1e-12);
    let cost = |s: f64, rss: f64| rss / noise + (s / prior_sigma).powi(2);
    let (i, &(s, _)) = fits
        .iter()
        .enumerate()
        .min_by(|a, b| cost(a.1 .0, a.1 .1.rss).total_cmp(&cost(b.1 .0, b.1 .1.rss)))?;
    // The minimum between the grid's points, through the parabola of its neighbours.
    let s = match (i.checked_sub(1).and_then(|j| fits.get(j)), fits.get(i + 1)) {
        // Neighbours on the grid (a focal length whose rays miss the ground leaves a gap).
        (Some(lo), Some(hi)) if (hi.0 - lo.0 - 2.0 * LOG_STEP).abs() < LOG_STEP / 2.0 => {
            let (c0, c1, c2) = (
                cost(lo.0, lo.1.rss),
                cost(s, fits[i].1.rss),
                cost(hi.0, hi.1.rss),
            );
            let curvature = c0 - 2.0 * c1 + c2;
            if curvature > 0.0 {
                s + 0.5 * LOG_STEP * (c0 - c2) / curvature
            } else {
                s
            }
        }
        _ => s,
    };
    let focal_px = prior_focal_px * s.exp();
    let fit = fit_at(pose, &photo, &map, focal_px)?;
    Some(Calibration {
        focal_px,
        nadir_map: Point2::from(fit.shift),
        rms_px: (fit.rss / pairs.len() as f64).sqrt(),
    })
}

/// A least-squares fit of the map points by the ground's (see [`fit_layers`]): the point
/// below the camera, and the residual.
struct LayeredFit {
    shift: Vector2<f64>,
    rss: f64,
}

/// The ground (in units of the altitude, origin below the camera) that focal length
/// `focal_px` sees at each photo pixel, fitted to the map points by [`fit_layers`].
fn fit_at(
    pose: &CameraPose,
    photo: &[Point2<f64>],
    map: &[Point2<f64>],
    focal_px: f64,
) -> Option<LayeredFit> {
    let width = f64::from(pose.camera.width);
    let camera = Camera {
        hfov_deg: 2.0 * (width / 2.0 / focal_px).atan().to_degrees(),
        ..pose.camera
    };
    let to_ground = camera.ground_homography_on(&pose.attitude, 1.0, pose.slope);
    let ground = photo
        .iter()
        .map(|p| to_ground.apply(*p))
        .collect::<Option<Vec<_>>>()?;
    fit_layers(&ground, map)
}

/// The least-squares fit of `to` by two similarities of `from` that share their shift (the
/// point below the camera): the ground's and the canopy's, whose tops a camera sees
/// farther out from below itself than where the map has them. Each point is in the layer
/// that fits it better, starting from the side of a single similarity it falls on.
fn fit_layers(from: &[Point2<f64>], to: &[Point2<f64>]) -> Option<LayeredFit> {
    let (single_turns, single) = layered(from, to, &vec![false; from.len()])?;
    let mut canopy: Vec<bool> = from
        .iter()
        .zip(to)
        .map(|(p, q)| {
            let predicted = single_turns[0] * p.coords;
            (q.coords - (predicted + single.shift)).dot(&predicted) < 0.0
        })
        .collect();
    let mut best = single;
    for _ in 0..4 {
        let Some((turns, fit)) = layered(from, to, &canopy) else {
            break;
        };
        best = fit;
        let next: Vec<bool> = from
            .iter()
            .zip(to)
            .map(|(p, q)| {
                let e = |t: &Matrix2<f64>| (q.coords - (t * p.coords + best.shift)).norm_squared();
                e(&turns[1]) < e(&turns[0])
            })
            .collect();
        if next == canopy {
            break;
        }
        canopy = next;
    }
    Some(best)
}

/// One layer's sums for the normal equations of `to = [[c, -s], [s, c]]·from + t`.
#[derive(Default)]
struct Sums {
    n: f64,
    /// Σ from, Σ to.
    from: Vector2<f64>,
    to: Vector2<f64>,
    /// Σ |from|², Σ from·to, Σ from×to.
    norm: f64,
    dot: f64,
    cross: f64,
}

impl Sums {
    fn add(&mut self, p: &Point2<f64>, q: &Point2<f64>) {
        self.n += 1.0;
        self.from += p.coords;
        self.to += q.coords;
        self.norm += p.coords.norm_squared();
        self.dot += p.coords.dot(&q.coords);
        self.cross += p.x * q.y - p.y * q.x;
    }
}

/// The two layers' scale·rotation matrices and their common shift, by linear least squares
/// in (c0, s0, c1, s1, tx, ty); a layer of fewer than 3 points, or of points bunched in one
/// place, joins the other.
fn layered(
    from: &[Point2<f64>],
    to: &[Point2<f64>],
    canopy: &[bool],
) -> Option<([Matrix2<f64>; 2], LayeredFit)> {
    let layer = |upper: bool| {
        from.iter()
            .zip(canopy)
            .filter(move |&(_, &c)| c == upper)
            .map(|(p, _)| p)
    };
    let upper = canopy.iter().filter(|&&c| c).count();
    let two = upper >= 3
        && from.len() - upper >= 3
        && spread_out(layer(true))
        && spread_out(layer(false));
    if !two && !spread_out(from.iter()) {
        return None;
    }
    let mut sums = [Sums::default(), Sums::default()];
    for ((p, q), &c) in from.iter().zip(to).zip(canopy) {
        sums[usize::from(two && c)].add(p, q);
    }
    // Rows (c, -s, 1, 0)·from = to.x and (s, c, 0, 1)·from = to.y, summed per layer.
    let mut normal = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    let mut rhs = nalgebra::SVector::<f64, 6>::zeros();
    for (k, l) in [(0, &sums[0]), (2, &sums[1])] {
        normal[(k, k)] = l.norm;
        normal[(k + 1, k + 1)] = l.norm;
        for (i, j, v) in [
            (k, 4, l.from.x),
            (k, 5, l.from.y),
            (k + 1, 4, -l.from.y),
            (k + 1, 5, l.from.x),
        ] {
            normal[(i, j)] = v;
            normal[(j, i)] = v;
        }
        rhs[k] = l.dot;
        rhs[k + 1] = l.cross;
    }
    normal[(4, 4)] = from.len() as f64;
    normal[(5, 5)] = from.len() as f64;
    let total = sums[0].to + sums[1].to;
    rhs[4] = total.x;
    rhs[5] = total.y;
    if !two {
        // The unused layer's unknowns: any value, as long as the system stays solvable.
        normal[(2, 2)] = 1.0;
        normal[(3, 3)] = 1.0;
    }
    let x = normal.cholesky()?.solve(&rhs);
    let turn = |k: usize| Matrix2::new(x[k], -x[k + 1], x[k + 1], x[k]);
    let turns = [turn(0), if two { turn(2) } else { turn(0) }];
    let shift = Vector2::new(x[4], x[5]);
    let rss: f64 = from
        .iter()
        .zip(to)
        .zip(canopy)
        .map(|((p, q), &c)| {
            let t = &turns[usize::from(two && c)];
            (q.coords - (t * p.coords + shift)).norm_squared()
        })
        .sum();
    rss.is_finite()
        .then_some((turns, LayeredFit { shift, rss }))
}

/// Whether `points` lie apart enough to fix a similarity's scale and rotation.
fn spread_out<'a>(points: impl Iterator<Item = &'a Point2<f64>> + Clone) -> bool {
    let n = points.clone().count() as f64;
    let mean = points.clone().map(|p| p.coords).sum::<Vector2<f64>>() / n;
    points
        .map(|p| (p.coords - mean).norm_squared())
        .sum::<f64>()
        > 1e-12 * n
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_geo::{Degrees, Heading};

    const CAM: Camera = Camera {
        width: 640,
        height: 480,
        hfov_deg: 66.0,
    };

    fn pose(pitch: f64, roll: f64) -> CameraPose {
        CameraPose {
            camera: CAM,
            attitude: Attitude {
                yaw: Heading::from_degrees(212.0).unwrap(),
                pitch: Degrees(pitch),
                roll: Degrees(roll),
            },
            slope: GroundSlope::LEVEL,
        }
    }

    /// A grid of photo pixels and the map pixels they see from `altitude` m over a map of
    /// `gsd` m/px whose pixel `nadir` lies below the camera, with a deterministic jitter of
    /// up to `noise` map pixels; every third one a tree top that the photo sees `relief`
    /// (its height over the camera's above it) farther out from the nadir than the map has it.
    fn views(
        pose: &CameraPose,
        altitude: f64,
        gsd: f64,
        nadir: Point2<f64>,
        noise: f64,
        relief: f64,
    ) -> Vec<(Point2<f64>, Point2<f64>)> {
        let to_ground =
            pose.camera
                .ground_homography_on(&pose.attitude, altitude / gsd, pose.slope);
        let mut k = 0u32;
        let mut out = Vec::new();
        for y in (20..480).step_by(40) {
            for x in (20..640).step_by(40) {
                k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                let j = |b: u32| (f64::from((k >> b) & 1023) / 1023.0 - 0.5) * 2.0 * noise;
                let p = Point2::new(f64::from(x), f64::from(y));
                let tree = out.len() % 3 == 0;
                let g = to_ground.apply(p).unwrap().coords / if tree { 1.0 + relief } else { 1.0 };
                out.push((p, Point2::new(nadir.x + g.x + j(2), nadir.y + g.y + j(12))));
            }
        }
        out
    }

    fn prior(focal_px: f64) -> FocalPrior {
        FocalPrior {
            focal_px,
            sigma: 0.1,
        }
    }

    #[test]
    fn a_tilted_photo_is_told_its_focal_length_and_nadir_whatever_the_prior() {
        let p = pose(-78.0, 6.0);
        let nadir = Point2::new(1200.0, 800.0);
        let pairs = views(&p, 480.0, 0.7, nadir, 0.5, 0.0);
        // The prior as a 14% altitude error would make it, and the default 73.7 deg lens's.
        for f in [CAM.focal_px() * 1.14, CAM.focal_px() / 1.14] {
            let c = calibrate(&p, &pairs, prior(f)).unwrap();
            assert!((c.focal_px / CAM.focal_px() - 1.0).abs() < 0.03, "{c:?}");
            // 480 m up and 13 deg off nadir: the prior's focal length alone is ~14 m off.
            assert!((c.nadir_map - nadir).norm() * 0.7 < 2.0, "{c:?}");
            assert!(c.rms_px < 0.6, "{c:?}");
        }
    }

    #[test]
    fn tree_tops_seen_farther_out_do_not_pass_for_a_keystone() {
        // From 150 m, 20 m trees under every third pair: seen 15% farther from the nadir.
        let p = pose(-80.0, -5.0);
        let nadir = Point2::new(900.0, 700.0);
        let pairs = views(&p, 150.0, 0.35, nadir, 0.5, 20.0 / 130.0);
        let c = calibrate(&p, &pairs, prior(CAM.focal_px() * 1.1)).unwrap();
        assert!((c.focal_px / CAM.focal_px() - 1.0).abs() < 0.04, "{c:?}");
        assert!((c.nadir_map - nadir).norm() * 0.35 < 1.0, "{c:?}");
    }

    #[test]
    fn a_straight_down_photo_keeps_the_prior() {
        let p = pose(-90.0, 0.0);
        let nadir = Point2::new(500.0, 400.0);
        let pairs = views(&p, 300.0, 0.35, nadir, 1.0, 0.0);
        let f = CAM.focal_px() * 1.1;
        let c = calibrate(&p, &pairs, prior(f)).unwrap();
        // Nothing to measure: the prior stands, and the nadir is the centre's point anyway.
        assert!((c.focal_px / f - 1.0).abs() < 0.02, "{c:?}");
        assert!((c.nadir_map - nadir).norm() < 1.0, "{c:?}");
    }

    #[test]
    fn too_few_or_coincident_pairs_measure_nothing() {
        let p = pose(-80.0, 0.0);
        let pairs = views(&p, 200.0, 0.35, Point2::new(0.0, 0.0), 0.0, 0.0);
        assert!(calibrate(&p, &pairs[..MIN_PAIRS - 1], prior(CAM.focal_px())).is_none());
        let same = vec![pairs[0]; 20];
        assert!(calibrate(&p, &same, prior(CAM.focal_px())).is_none());
        assert!(calibrate(&p, &pairs, prior(f64::NAN)).is_none());
    }

    #[test]
    fn two_priors_meet_where_their_weights_say() {
        let a = FocalPrior {
            focal_px: 400.0,
            sigma: 0.1,
        };
        let b = FocalPrior {
            focal_px: 500.0,
            sigma: 0.2,
        };
        let both = a.and(b);
        let expected = (0.8 * 400f64.ln() + 0.2 * 500f64.ln()).exp();
        assert!((both.focal_px - expected).abs() < 1e-9, "{both:?}");
        assert!(
            (both.sigma - (1.0f64 / 125.0).sqrt()).abs() < 1e-12,
            "{both:?}"
        );
    }
}
