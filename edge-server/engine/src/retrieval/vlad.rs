//! VLAD (Jégou et al., "Aggregating local descriptors into a compact image representation",
//! 2010): a set of local descriptors as one vector, the sum of their residuals to the nearest
//! word of a small codebook, per word. Sums are additive, so a map window's vector is built
//! from its blocks' sums; normalising each word's part on its own ("intra-normalisation",
//! Arandjelović and Zisserman, "All about VLAD", 2013) keeps a texture repeated over a whole
//! field from outweighing the rest.
//!
//! The codebook is learnt from the map's own descriptors by k-means (Lloyd's iterations from
//! evenly spread seeds): twenty lines of ndarray products, deterministic for a given map, so
//! no clustering crate (linfa's dependency tree) is pulled in for it.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

use crate::features::Features;

/// Descriptors a codebook is learnt from at most (evenly strided over the map's).
const MAX_TRAINING: usize = 20_000;
/// Rows whose closeness to the words is computed at once (with 4096 words, 16 MB).
const CLOSENESS_ROWS: usize = 1024;

/// The visual words: `k` centres of `dim`-long descriptors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Codebook {
    /// Descriptor length.
    pub dim: usize,
    /// Row-major centres, `dim` floats each.
    pub centres: Vec<f32>,
}

impl Codebook {
    /// Learns `k` words from `descriptors` (row-major, `dim` each) in `iterations` rounds;
    /// `None` when there are fewer descriptors than words.
    pub fn train(descriptors: &[f32], dim: usize, k: usize, iterations: usize) -> Option<Self> {
        let n = descriptors.len().checked_div(dim)?;
        if k == 0 || n < k {
            return None;
        }
        let stride = n.div_ceil(MAX_TRAINING);
        let sample: Vec<f32> = descriptors
            .chunks_exact(dim)
            .step_by(stride)
            .flatten()
            .copied()
            .collect();
        let sample = Array2::from_shape_vec((sample.len() / dim, dim), sample).ok()?;
        let m = sample.nrows();
        let seeds: Vec<f32> = (0..k)
            .flat_map(|i| sample.row(i * m / k).to_vec())
            .collect();
        let mut book = Self {
            dim,
            centres: seeds,
        };
        for _ in 0..iterations {
            let words = book.assign(sample.view());
            let mut sums = Array2::<f32>::zeros((k, dim));
            let mut counts = vec![0usize; k];
            for (row, &w) in sample.rows().into_iter().zip(&words) {
                sums.row_mut(w).scaled_add(1.0, &row);
                counts[w] += 1;
            }
            // An empty word keeps its centre.
            for (w, &c) in counts.iter().enumerate().filter(|(_, &c)| c > 0) {
                let mean = sums.row(w).mapv(|v| v / c as f32);
                book.centres[w * dim..(w + 1) * dim].copy_from_slice(mean.as_slice()?);
            }
        }
        Some(book)
    }

    /// Number of words.
    pub fn words(&self) -> usize {
        self.centres.len().checked_div(self.dim).unwrap_or(0)
    }

    /// Length of a VLAD vector (and of [`Codebook::residual_sums`]).
    pub fn vector_len(&self) -> usize {
        self.centres.len()
    }

    fn centres(&self) -> ArrayView2<'_, f32> {
        ArrayView2::from_shape((self.words(), self.dim), &self.centres)
            .expect("centres hold words x dim floats")
    }

    /// `f` of each row of `descriptors`'s closeness to every word (`2 c.x - |c|^2`, larger
    /// for a nearer word: the squared distance less the row's own length), in row order,
    /// [`CLOSENESS_ROWS`] rows at a time so the products stay a few MB whatever the count.
    fn per_row<T>(
        &self,
        descriptors: ArrayView2<'_, f32>,
        mut f: impl FnMut(ArrayView1<'_, f32>) -> T,
    ) -> Vec<T> {
        let centres = self.centres();
        let norms = Array1::from_iter(centres.rows().into_iter().map(|c| c.dot(&c)));
        let mut out = Vec::with_capacity(descriptors.nrows());
        for chunk in descriptors.axis_chunks_iter(Axis(0), CLOSENESS_ROWS) {
            let mut dots = chunk.dot(&centres.t());
            for mut row in dots.rows_mut() {
                row.zip_mut_with(&norms, |d, n| *d = 2.0 * *d - n);
                out.push(f(row.view()));
            }
        }
        out
    }

    /// The nearest word of each row of `descriptors`.
    fn assign(&self, descriptors: ArrayView2<'_, f32>) -> Vec<usize> {
        self.per_row(descriptors, |row| {
            (0..row.len())
                .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0)
        })
    }

    /// The `n` nearest words of each row of `descriptors`, nearest first, `n` per row (fewer
    /// when the codebook has fewer words).
    pub fn nearest_words(&self, descriptors: ArrayView2<'_, f32>, n: usize) -> Vec<Vec<usize>> {
        self.per_row(descriptors, |row| {
            let mut words: Vec<usize> = (0..row.len()).collect();
            let n = n.min(words.len());
            if n > 0 && n < words.len() {
                words.select_nth_unstable_by(n - 1, |&a, &b| row[b].total_cmp(&row[a]));
            }
            words.truncate(n);
            words.sort_by(|&a, &b| row[b].total_cmp(&row[a]));
            words
        })
    }

    /// Whether the centres are whole words of `dim`, at most `max_words` of them (a cache
    /// read back must: the products above are rows x words).
    pub fn is_sound(&self, max_words: usize) -> bool {
        self.dim > 0 && self.centres.len() % self.dim == 0 && self.words() <= max_words
    }

    /// Each word's sum of residuals (descriptor minus word) over the keypoints `members` of
    /// `features`: the unnormalised VLAD, additive over disjoint sets.
    pub fn residual_sums(&self, features: &Features, members: &[u32]) -> Vec<f32> {
        let mut sums = vec![0.0f32; self.vector_len()];
        if members.is_empty() || features.dim != self.dim {
            return sums;
        }
        let rows: Vec<f32> = members
            .iter()
            .flat_map(|&i| features.descriptor(i as usize).iter().copied())
            .collect();
        let rows =
            ArrayView2::from_shape((members.len(), self.dim), &rows).expect("members x dim floats");
        for (row, w) in rows.rows().into_iter().zip(self.assign(rows)) {
            let centre = &self.centres[w * self.dim..(w + 1) * self.dim];
            for ((s, x), c) in sums[w * self.dim..].iter_mut().zip(row).zip(centre) {
                *s += x - c;
            }
        }
        sums
    }

    /// The VLAD vector of residual sums: each word's part scaled to unit length (an absent
    /// word's stays zero), the signed square root of each element (damps the few large
    /// components that repeated structures make), then the whole to unit length.
    pub fn normalise(&self, mut sums: Vec<f32>) -> Vec<f32> {
        for part in sums.chunks_exact_mut(self.dim) {
            scale_to_unit(part);
        }
        sums.iter_mut()
            .for_each(|x| *x = x.signum() * x.abs().sqrt());
        scale_to_unit(&mut sums);
        sums
    }

    /// The VLAD vector of every keypoint of `features`.
    pub fn describe(&self, features: &Features) -> Vec<f32> {
        let all: Vec<u32> = (0..features.len() as u32).collect();
        self.normalise(self.residual_sums(features, &all))
    }
}

fn scale_to_unit(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` unit descriptors of dimension 4 near axis `axis` (sign `s`), spread by `i`.
    fn near(axis: usize, s: f32, n: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|i| {
                let mut d = [0.05 * (i % 3) as f32; 4];
                d[axis] = s;
                let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
                d.map(|x| x / norm)
            })
            .collect()
    }

    fn features(descriptors: Vec<f32>) -> Features {
        let n = descriptors.len() / 4;
        Features {
            keypoints: vec![[0.0, 0.0]; n],
            scores: vec![1.0; n],
            descriptors,
            dim: 4,
        }
    }

    #[test]
    fn nearest_words_come_nearest_first_as_many_as_asked() {
        // Words along +x, +y, -x; a row between +x and +y, nearer +x.
        let book = Codebook {
            dim: 2,
            centres: vec![1.0, 0.0, 0.0, 1.0, -1.0, 0.0],
        };
        let rows = ndarray::arr2(&[[0.8f32, 0.6], [-1.0, 0.1]]);
        let near = book.nearest_words(rows.view(), 2);
        assert_eq!(near, vec![vec![0, 1], vec![2, 1]]);
        assert_eq!(book.nearest_words(rows.view(), 9)[0], vec![0, 1, 2]);
        assert_eq!(book.assign(rows.view()), vec![0, 2]);
        assert!(book.is_sound(3) && !book.is_sound(2));
        let torn = Codebook {
            centres: vec![1.0; 5],
            ..book
        };
        assert!(!torn.is_sound(3));
    }

    #[test]
    fn kmeans_finds_the_clusters_and_needs_enough_descriptors() {
        let mut all = near(0, 1.0, 30);
        all.extend(near(1, 1.0, 30));
        all.extend(near(2, -1.0, 30));
        let book = Codebook::train(&all, 4, 3, 10).unwrap();
        assert_eq!(book.words(), 3);
        let mut dominant: Vec<usize> = book
            .centres
            .chunks_exact(4)
            .map(|c| {
                (0..4)
                    .max_by(|&a, &b| c[a].abs().total_cmp(&c[b].abs()))
                    .unwrap()
            })
            .collect();
        dominant.sort();
        assert_eq!(dominant, vec![0, 1, 2]);
        assert!(Codebook::train(&all[..8], 4, 3, 10).is_none());
        assert!(Codebook::train(&all, 4, 0, 10).is_none());
    }

    #[test]
    fn vlad_is_unit_length_additive_and_tells_sets_apart() {
        let mut all = near(0, 1.0, 20);
        all.extend(near(1, 1.0, 20));
        all.extend(near(3, 1.0, 20));
        let book = Codebook::train(&all, 4, 3, 10).unwrap();
        let f = features(all.clone());
        let v = book.describe(&f);
        assert!((v.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5);
        // Sums over two halves add up to the sum over all.
        let (a, b): (Vec<u32>, Vec<u32>) = (0..60u32).partition(|i| i % 2 == 0);
        let whole = book.residual_sums(&f, &(0..60).collect::<Vec<_>>());
        let parts: Vec<f32> = book
            .residual_sums(&f, &a)
            .iter()
            .zip(book.residual_sums(&f, &b))
            .map(|(x, y)| x + y)
            .collect();
        assert!(whole.iter().zip(&parts).all(|(x, y)| (x - y).abs() < 1e-4));
        // A set is nearer to itself than to a set of other words.
        let first = book.describe(&features(all[..80].to_vec()));
        let other = book.describe(&features(near(3, 1.0, 20)));
        let dot = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f32>();
        assert!(dot(&first, &first) > dot(&first, &other) + 0.2);
        // No descriptors: the zero vector, not NaN.
        assert!(book
            .describe(&features(Vec::new()))
            .iter()
            .all(|&x| x == 0.0));
    }
}
