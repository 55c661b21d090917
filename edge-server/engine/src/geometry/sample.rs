//! Minimal samples: the pairs in sampling order (best weights first) and the 2-point
//! similarity drawn from them.

use nalgebra::Matrix3;
use rand::rngs::SmallRng;
use rand::Rng;

use super::homography::{Homography, PointPair};

/// With informative weights, sampling starts among this many best-weighted pairs and the
/// pool grows (PROSAC-like) to all pairs by the iteration limit.
const PROSAC_MIN_POOL: usize = 16;

/// `map = [a −b; b a]·photo + t`: scale √(a²+b²), rotation atan2(b, a).
pub(super) struct Similarity {
    pub(super) a: f64,
    pub(super) b: f64,
    pub(super) tx: f64,
    pub(super) ty: f64,
}

impl Similarity {
    /// The similarity through two pairs; `None` if their photo points are too close.
    pub(super) fn from_sample(data: &Data, i: usize, j: usize, min_span2: f64) -> Option<Self> {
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

    pub(super) fn homography(&self) -> Homography {
        Homography(Matrix3::new(
            self.a, -self.b, self.tx, self.b, self.a, self.ty, 0.0, 0.0, 1.0,
        ))
    }
}

/// The finite pairs as structure-of-arrays (for tight scoring loops), in sampling order.
pub(super) struct Data {
    pub(super) px: Vec<f64>,
    pub(super) py: Vec<f64>,
    pub(super) qx: Vec<f64>,
    pub(super) qy: Vec<f64>,
    /// Index of each entry in the caller's slice.
    pub(super) index: Vec<usize>,
    /// Whether entries are sorted by informative (not all equal) weights.
    prioritised: bool,
}

impl Data {
    pub(super) fn new(pairs: &[PointPair]) -> Self {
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

    pub(super) fn len(&self) -> usize {
        self.index.len()
    }

    /// Two distinct entries from the current sampling pool: the best-weighted prefix that
    /// grows like PROSAC's (size ∝ √iteration) to everything by `growth_end` iterations.
    pub(super) fn sample(
        &self,
        iteration: usize,
        growth_end: usize,
        rng: &mut SmallRng,
    ) -> (usize, usize) {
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
}
