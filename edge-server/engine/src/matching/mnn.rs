//! Mutual nearest neighbour matching of L2-normalised descriptors by dot product.
//!
//! Built for ~1000 photo keypoints against up to ~20000 map keypoints on a small CPU: the
//! similarity matrix is never stored whole; it is computed a block of train rows at a time by
//! a matrix product and swept for each query's best two and each train row's best query.
//! Query ranges run on `available_parallelism` scoped threads and their per-train bests are
//! merged.

use ndarray::{Array2, ArrayView2};

use super::{ImageSize, Match, Matcher, Places};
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
/// Query rows per thread are a multiple of this (whole cache lines of results).
const ROWS: usize = 16;
/// Train rows whose similarities to a thread's queries are computed at once (with ~500
/// queries a thread, 4 MB of them).
const TRAIN_BLOCK: usize = 2048;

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

    /// The best two of `self` and `other` (the bests of two disjoint sets of train rows).
    #[inline]
    fn merge(self, other: Self) -> Self {
        let (hi, lo) = if other.best > self.best {
            (other, self)
        } else {
            (self, other)
        };
        Self {
            best: hi.best,
            second: hi.second.max(lo.best),
            index: hi.index,
        }
    }
}

/// Scans queries `q0..q1` against all of `train`: each query's [`RowBest`] within each of
/// `groups` groups of train rows (`group(j)` is row `j`'s; row-major, a query's groups
/// together) and, per train row, the best similarity and query index among these queries.
/// Similarities come a block of train rows at a time from one matrix product (ndarray's,
/// which picks the CPU's widest vector instructions at run time), so only `q1 - q0` x
/// [`TRAIN_BLOCK`] of them exist at once.
fn scan(
    query: &Features,
    train: &Features,
    (q0, q1): (usize, usize),
    groups: usize,
    group: impl Fn(usize) -> usize,
) -> (Vec<RowBest>, Vec<(f32, u32)>) {
    let d = query.dim;
    let n = q1 - q0;
    let q = ArrayView2::from_shape((n, d), &query.descriptors[q0 * d..q1 * d])
        .expect("descriptor rows of the stated length");
    let mut rows = vec![RowBest::NONE; n * groups];
    let mut cols = vec![(f32::NEG_INFINITY, u32::MAX); train.len()];
    let mut sims = Array2::<f32>::zeros((n, TRAIN_BLOCK.min(train.len())));
    for (b, block) in train.descriptors.chunks(TRAIN_BLOCK * d).enumerate() {
        let m = block.len() / d;
        let t =
            ArrayView2::from_shape((m, d), block).expect("descriptor rows of the stated length");
        let mut s = sims.slice_mut(ndarray::s![.., ..m]);
        ndarray::linalg::general_mat_mul(1.0, &q, &t.t(), 0.0, &mut s);
        let j0 = b * TRAIN_BLOCK;
        for (i, row) in s.rows().into_iter().enumerate() {
            let bests = &mut rows[i * groups..(i + 1) * groups];
            for (k, (&v, col)) in row.iter().zip(&mut cols[j0..j0 + m]).enumerate() {
                bests[group(j0 + k)].offer(v, (j0 + k) as u32);
                // Strict > keeps the lowest query index on ties.
                if v > col.0 {
                    *col = (v, (q0 + i) as u32);
                }
            }
        }
    }
    (rows, cols)
}

/// Each query's best train rows within each group of them, and each train row's best query:
/// the mutual nearest neighbours within any union of groups follow from them.
struct Bests {
    groups: usize,
    rows: Vec<RowBest>,
    cols: Vec<(f32, u32)>,
}

impl MutualNearest {
    /// Mutual nearest neighbours of `query` in `train` (descriptors of equal length).
    pub fn matches(&self, query: &Features, train: &Features) -> Result<Vec<Match>, EngineError> {
        let bests = self.bests(query, train, 1, |_| 0)?;
        Ok(self.mutual(&bests, [0]))
    }

    /// Mutual nearest neighbours of `query` within each place of `train` on its own: one
    /// pass over the similarities whatever the places' overlap.
    pub fn matches_by_place(
        &self,
        query: &Features,
        train: &Features,
        places: &Places,
    ) -> Result<Vec<Vec<Match>>, EngineError> {
        if places.group_of.len() != train.len()
            || places.group_of.iter().any(|&g| g as usize >= places.groups)
            || places
                .places
                .iter()
                .flatten()
                .any(|&g| g as usize >= places.groups)
        {
            return Err(EngineError::Invalid(
                "places do not fit the train rows (a group for each, places within them)".into(),
            ));
        }
        let bests = self.bests(query, train, places.groups, |j| places.group_of[j] as usize)?;
        Ok(places
            .places
            .iter()
            .map(|p| self.mutual(&bests, p.iter().map(|&g| g as usize)))
            .collect())
    }

    /// The [`Bests`] of `query` against `train` with its rows in `groups` groups.
    fn bests(
        &self,
        query: &Features,
        train: &Features,
        groups: usize,
        group: impl Fn(usize) -> usize + Copy + Send,
    ) -> Result<Bests, EngineError> {
        if query.is_empty() || train.is_empty() {
            return Ok(Bests {
                groups,
                rows: Vec::new(),
                cols: Vec::new(),
            });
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
            scan(query, train, (0, n), groups, group)
        } else {
            let chunk = n.div_ceil(threads).next_multiple_of(ROWS);
            let parts: Vec<_> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..n)
                    .step_by(chunk)
                    .map(|q0| {
                        s.spawn(move || {
                            scan(query, train, (q0, (q0 + chunk).min(n)), groups, group)
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join()).collect()
            });
            let mut rows = Vec::with_capacity(n * groups);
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
        Ok(Bests { groups, rows, cols })
    }

    /// The mutual nearest neighbours within the union of `groups`.
    fn mutual(&self, bests: &Bests, groups: impl IntoIterator<Item = usize> + Clone) -> Vec<Match> {
        let ratio2 = self.max_ratio * self.max_ratio;
        bests
            .rows
            .chunks_exact(bests.groups.max(1))
            .enumerate()
            .filter_map(|(i, row)| {
                let r = groups
                    .clone()
                    .into_iter()
                    .fold(RowBest::NONE, |acc, g| acc.merge(row[g]));
                let j = r.index as usize;
                let mutual = j < bests.cols.len() && bests.cols[j].1 as usize == i;
                // distances of unit vectors: |a - b|^2 = 2 - 2 s
                let ratio_ok =
                    self.max_ratio >= 1.0 || (2.0 - 2.0 * r.best) < ratio2 * (2.0 - 2.0 * r.second);
                (mutual && r.best >= self.min_similarity && ratio_ok).then(|| Match {
                    query: i as u32,
                    train: r.index,
                    score: r.best.clamp(0.0, 1.0),
                })
            })
            .collect()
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

    fn match_places(
        &self,
        query: &Features,
        _query_size: ImageSize,
        train: &Features,
        _train_size: ImageSize,
        places: &Places,
    ) -> Result<Vec<Vec<Match>>, EngineError> {
        self.matches_by_place(query, train, places)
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

    /// MNN through the trait's own [`Matcher::match_places`]: each place's rows matched alone.
    struct PlaceByPlace(MutualNearest);

    impl Matcher for PlaceByPlace {
        fn name(&self) -> &'static str {
            "mnn, place by place"
        }

        fn match_features(
            &self,
            query: &Features,
            _: ImageSize,
            train: &Features,
            _: ImageSize,
        ) -> Result<Vec<Match>, EngineError> {
            self.0.matches(query, train)
        }
    }

    #[test]
    fn each_place_matches_as_its_rows_alone_would() {
        let mut rng = SmallRng::seed_from_u64(11);
        let q = random_features(300, 16, &mut rng);
        let t = random_features(900, 16, &mut rng);
        let places = Places {
            group_of: (0..900).map(|j| (j * 7 % 6) as u32).collect(),
            groups: 6,
            // Overlapping, one group alone, all of them.
            places: vec![vec![0, 1, 2], vec![2, 3], vec![5], (0..6).collect()],
        };
        let pairs = |m: Vec<Vec<Match>>| -> Vec<Vec<(u32, u32)>> {
            m.iter()
                .map(|p| p.iter().map(|m| (m.query, m.train)).collect())
                .collect()
        };
        for mnn in [
            MutualNearest {
                min_similarity: -1.0,
                max_ratio: 1.0,
            },
            MutualNearest {
                min_similarity: 0.2,
                max_ratio: 0.95,
            },
        ] {
            let size = (100, 100);
            let one_pass = mnn.match_places(&q, size, &t, size, &places).unwrap();
            let alone = PlaceByPlace(mnn)
                .match_places(&q, size, &t, size, &places)
                .unwrap();
            assert!(one_pass.iter().all(|p| !p.is_empty()));
            assert_eq!(pairs(one_pass), pairs(alone));
        }
        let beyond = Places {
            places: vec![vec![6]],
            ..places
        };
        assert!(MutualNearest::default()
            .matches_by_place(&q, &t, &beyond)
            .is_err());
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
