//! MSAC scoring of hypotheses against the pairs.

use super::homography::Homography;
use super::sample::{Data, Similarity};

/// Similarity hypotheses are scored in chunks of this many pairs, abandoning the hypothesis
/// as soon as its cost exceeds the best so far.
const SCORE_CHUNK: usize = 128;

impl Data {
    /// MSAC cost of a similarity, abandoned (returning a value ≥ `bail`) once it exceeds
    /// `bail`.
    pub(super) fn similarity_cost(&self, s: &Similarity, thr2: f64, bail: f64) -> f64 {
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

    pub(super) fn error_sq(&self, h: &Homography, k: usize) -> f64 {
        h.transfer_error_sq(self.px[k], self.py[k], self.qx[k], self.qy[k])
    }

    /// Entries within `collect_thr2` and the MSAC cost at `score_thr2`, in one pass.
    pub(super) fn evaluate(
        &self,
        h: &Homography,
        collect_thr2: f64,
        score_thr2: f64,
    ) -> (Vec<usize>, f64) {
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

    pub(super) fn cost(&self, h: &Homography, thr2: f64) -> f64 {
        (0..self.len()).map(|k| self.error_sq(h, k).min(thr2)).sum()
    }
}
