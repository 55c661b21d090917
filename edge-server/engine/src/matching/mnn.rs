//! Mutual nearest neighbour matching of L2-normalised descriptors by dot product.
//!
//! Built for ~1000 photo keypoints against up to ~20000 map keypoints on a small CPU: the
//! similarity matrix is never stored; blocks of four query rows are swept over all train rows
//! (SIMD-friendly fixed-width accumulators), keeping each query's best two and each train
//! row's best query. Query ranges run on `available_parallelism` scoped threads and their
//! per-train bests are merged.

use super::{ImageSize, Match, Matcher};
use crate::features::Features;
use crate::EngineError;

/// Mutual nearest neighbour matcher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MutualNearest {
    /// Minimum cosine similarity of an accepted match (XFeat's own matcher uses 0.82).
    pub min_similarity: f32,
    /// Lowe's ratio test on descriptor distances: a query's best match must be closer than
    /// `max_ratio` times its second best. `1.0` disables the test.
    pub max_ratio: f32,
}

impl Default for MutualNearest {
    fn default() -> Self {
        Self {
            min_similarity: 0.82,
            max_ratio: 1.0,
        }
    }
}

/// Below this many similarity evaluations threads cost more than they save.
const PARALLEL_MIN_WORK: usize = 2_000_000;
/// Query rows evaluated together against each train row (register blocking).
const ROWS: usize = 4;
/// Accumulator width; descriptor lengths that are multiples of it vectorise fully.
const LANES: usize = 8;

/// Best and second-best similarity of a query row, and the best's train index.
#[derive(Clone, Copy)]
struct RowBest {
    best: f32,
    second: f32,
    index: u32,
}

impl RowBest {
    const NONE: Self = Self {
        best: f32::NEG_INFINITY,
        second: f32::NEG_INFINITY,
        index: u32::MAX,
    };

    #[inline]
    fn offer(&mut self, s: f32, j: u32) {
        if s > self.best {
            self.second = self.best;
            self.best = s;
            self.index = j;
        } else if s > self.second {
            self.second = s;
        }
    }
}

/// Dot products of `ROWS` query rows with one train row.
#[inline]
fn dots(q: [&[f32]; ROWS], t: &[f32]) -> [f32; ROWS] {
    // LANES independent accumulators per row let the lane loop compile to packed multiply-adds
    // (measured faster here than iterator-zipped variants)
    let mut acc = [[0f32; LANES]; ROWS];
    let body = t.len() / LANES * LANES;
    for (k, tc) in t[..body].chunks_exact(LANES).enumerate() {
        for r in 0..ROWS {
            let qc = &q[r][k * LANES..(k + 1) * LANES];
            for l in 0..LANES {
                acc[r][l] += qc[l] * tc[l];
            }
        }
    }
    std::array::from_fn(|r| {
        acc[r].iter().sum::<f32>()
            + q[r][body..]
                .iter()
                .zip(&t[body..])
                .map(|(a, b)| a * b)
                .sum::<f32>()
    })
}

/// Scans queries `q0..q1` against all of `train`: each query's [`RowBest`] and, per train row,
/// the best similarity and query index among these queries.
fn scan(
    query: &Features,
    train: &Features,
    q0: usize,
    q1: usize,
) -> (Vec<RowBest>, Vec<(f32, u32)>) {
    let d = query.dim;
    let mut rows = vec![RowBest::NONE; q1 - q0];
    let mut cols = vec![(f32::NEG_INFINITY, u32::MAX); train.len()];
    let zero = vec![0f32; d];
    let mut i = q0;
    while i < q1 {
        let n = (q1 - i).min(ROWS);
        // pad a short final block with zero rows; their results are ignored
        let q: [&[f32]; ROWS] = std::array::from_fn(|r| {
            if r < n {
                query.descriptor(i + r)
            } else {
                &zero[..]
            }
        });
        // bests of this block stay in registers during the sweep
        let mut best = [RowBest::NONE; ROWS];
        for (j, (t, col)) in train
            .descriptors
            .chunks_exact(d)
            .zip(cols.iter_mut())
            .enumerate()
        {
            let s = dots(q, t);
            let mut top = (f32::NEG_INFINITY, 0);
            for r in 0..n {
                best[r].offer(s[r], j as u32);
                if s[r] > top.0 {
                    top = (s[r], r);
                }
            }
            if top.0 > col.0 {
                *col = (top.0, (i + top.1) as u32);
            }
        }
        rows[i - q0..i - q0 + n].copy_from_slice(&best[..n]);
        i += n;
    }
    (rows, cols)
}

impl MutualNearest {
    /// Mutual nearest neighbours of `query` in `train` (descriptors of equal length).
    pub fn matches(&self, query: &Features, train: &Features) -> Result<Vec<Match>, EngineError> {
        if query.is_empty() || train.is_empty() {
            return Ok(Vec::new());
        }
        if query.dim != train.dim || query.dim == 0 {
            return Err(EngineError::Invalid(format!(
                "descriptor lengths differ or are zero: {} vs {}",
                query.dim, train.dim
            )));
        }
        for f in [query, train] {
            if f.descriptors.len() != f.len() * f.dim {
                return Err(EngineError::Invalid(format!(
                    "{} descriptors of length {} for {} keypoints",
                    f.descriptors.len(),
                    f.dim,
                    f.len()
                )));
            }
        }
        let (n, m) = (query.len(), train.len());
        let threads = if n * m * query.dim < PARALLEL_MIN_WORK {
            1
        } else {
            std::thread::available_parallelism()
                .map_or(1, |t| t.get())
                .min(n.div_ceil(ROWS))
        };
        let (rows, cols) = if threads <= 1 {
            scan(query, train, 0, n)
        } else {
            let chunk = n.div_ceil(threads).next_multiple_of(ROWS);
            let parts: Vec<_> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..n)
                    .step_by(chunk)
                    .map(|q0| s.spawn(move || scan(query, train, q0, (q0 + chunk).min(n))))
                    .collect();
                handles.into_iter().map(|h| h.join()).collect()
            });
            let mut rows = Vec::with_capacity(n);
            let mut cols = vec![(f32::NEG_INFINITY, u32::MAX); m];
            for part in parts {
                let (r, c) =
                    part.map_err(|_| EngineError::Runtime("MNN worker thread panicked".into()))?;
                rows.extend(r);
                // parts come in query order, so strict > keeps the lowest index on ties
                for (acc, x) in cols.iter_mut().zip(c) {
                    if x.0 > acc.0 {
                        *acc = x;
                    }
                }
            }
            (rows, cols)
        };

        let ratio2 = self.max_ratio * self.max_ratio;
        Ok(rows
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                let j = r.index as usize;
                let mutual = j < m && cols[j].1 as usize == i;
                // distances of unit vectors: |a - b|^2 = 2 - 2 s
                let ratio_ok =
                    self.max_ratio >= 1.0 || (2.0 - 2.0 * r.best) < ratio2 * (2.0 - 2.0 * r.second);
                (mutual && r.best >= self.min_similarity && ratio_ok).then(|| Match {
                    query: i as u32,
                    train: r.index,
                    score: r.best.clamp(0.0, 1.0),
                })
            })
            .collect())
    }
}

impl Matcher for MutualNearest {
    fn name(&self) -> &'static str {
        "mnn"
    }

    fn match_features(
        &self,
        query: &Features,
        _query_size: ImageSize,
        train: &Features,
        _train_size: ImageSize,
    ) -> Result<Vec<Match>, EngineError> {
        self.matches(query, train)
    }
}

#[cfg(test)]
mod tests {
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    use super::*;

    fn random_features(n: usize, dim: usize, rng: &mut SmallRng) -> Features {
        let mut f = Features::empty(dim);
        for i in 0..n {
            let mut d: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() - 0.5).collect();
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= norm);
            f.keypoints.push([i as f32, 0.0]);
            f.scores.push(1.0);
            f.descriptors.extend(d);
        }
        f
    }

    /// Straightforward O(n m) reference.
    fn brute(q: &Features, t: &Features, min_sim: f32) -> Vec<(u32, u32)> {
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
        let best = |a: &[f32], set: &Features| {
            (0..set.len()).fold((f32::NEG_INFINITY, 0), |acc, j| {
                let s = dot(a, set.descriptor(j));
                if s > acc.0 {
                    (s, j)
                } else {
                    acc
                }
            })
        };
        (0..q.len())
            .filter_map(|i| {
                let (s, j) = best(q.descriptor(i), t);
                (best(t.descriptor(j), q).1 == i && s >= min_sim).then_some((i as u32, j as u32))
            })
            .collect()
    }

    #[test]
    fn recovers_noisy_permutation() {
        let mut rng = SmallRng::seed_from_u64(7);
        let train = random_features(3000, 64, &mut rng);
        // queries: noisy copies of train rows 5, 10, 15, ... plus unrelated ones
        let mut query = Features::empty(64);
        for k in 0..200 {
            let mut d: Vec<f32> = train
                .descriptor(5 * k)
                .iter()
                .map(|x| x + 0.01 * (rng.random::<f32>() - 0.5))
                .collect();
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= norm);
            query.keypoints.push([0.0, 0.0]);
            query.scores.push(1.0);
            query.descriptors.extend(d);
        }
        let noise = random_features(50, 64, &mut rng);
        for i in 0..noise.len() {
            query.push_from(&noise, i);
        }
        let m = MutualNearest::default().matches(&query, &train).unwrap();
        assert_eq!(m.len(), 200);
        assert!(m.iter().all(|x| x.train == 5 * x.query && x.score > 0.99));
    }

    #[test]
    fn agrees_with_brute_force_single_and_multi_threaded() {
        let mut rng = SmallRng::seed_from_u64(3);
        for (n, m, dim) in [(7, 13, 3), (101, 250, 64), (1001, 2600, 64), (130, 90, 128)] {
            let q = random_features(n, dim, &mut rng);
            let t = random_features(m, dim, &mut rng);
            let mnn = MutualNearest {
                min_similarity: -1.0,
                max_ratio: 1.0,
            };
            let got: Vec<_> = mnn
                .matches(&q, &t)
                .unwrap()
                .iter()
                .map(|x| (x.query, x.train))
                .collect();
            assert_eq!(got, brute(&q, &t, -1.0), "{n}x{m}x{dim}");
        }
    }

    #[test]
    fn ratio_and_similarity_thresholds() {
        let f = |rows: &[[f32; 2]]| Features {
            keypoints: vec![[0.0, 0.0]; rows.len()],
            scores: vec![1.0; rows.len()],
            descriptors: rows.iter().flatten().copied().collect(),
            dim: 2,
        };
        let a = 0.3f32;
        let q = f(&[[1.0, 0.0]]);
        let t = f(&[[a.cos(), a.sin()], [a.cos(), -a.sin()]]); // two equally good candidates
        let loose = MutualNearest {
            min_similarity: 0.5,
            max_ratio: 1.0,
        };
        assert_eq!(loose.matches(&q, &t).unwrap().len(), 1);
        let strict = MutualNearest {
            min_similarity: 0.5,
            max_ratio: 0.8,
        };
        assert!(strict.matches(&q, &t).unwrap().is_empty());
        let high = MutualNearest {
            min_similarity: 0.99,
            max_ratio: 1.0,
        };
        assert!(high.matches(&q, &t).unwrap().is_empty());
    }

    #[test]
    fn empty_and_mismatched_inputs() {
        let mut rng = SmallRng::seed_from_u64(1);
        let a = random_features(10, 64, &mut rng);
        let b = random_features(10, 32, &mut rng);
        let mnn = MutualNearest::default();
        assert!(mnn.matches(&Features::empty(64), &a).unwrap().is_empty());
        assert!(mnn.matches(&a, &Features::empty(64)).unwrap().is_empty());
        assert!(mnn.matches(&a, &b).is_err());
    }
}
