//! One level's windows and the shortlist of a photo.
//!
//! The level is cut into square blocks; its keypoints are listed per block. A window is
//! `WINDOW_BLOCKS` x `WINDOW_BLOCKS` blocks, one block apart, so every place lies well
//! inside some window; its VLAD vector is built from its blocks' residual sums. Each block's
//! best keypoints are its landmarks, listed by their word of a vocabulary (an inverted file),
//! so a photo keypoint finds the landmark it resembles among those of a few words, not among
//! all of the map's. A photo's shortlist is the windows most like it, best first, taken until
//! their blocks hold the keypoint budget: the matcher then sees those keypoints only.

use std::collections::HashMap;

use ndarray::{Array2, ArrayView1, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

use super::vlad::Codebook;
use crate::features::Features;
use crate::map::MapPx;

/// Side of a window, in blocks.
const WINDOW_BLOCKS: u32 = 2;
/// A block's best-scored keypoints that vote (its landmarks): about a thirteenth of a 320-px
/// block at 4000 keypoints per MP.
const LANDMARKS: usize = 32;
/// Words of the landmark vocabulary a photo keypoint looks its landmark up in: its nearest
/// 16 (of 128 words on the WildNav map, 1024 on it with 8 mirrored copies), since a word's
/// boundary may fall between a keypoint and its landmark. With 4 or 8 the hard and easy sets
/// lost 1-3 photos each at 9x, with 32 no more were fixed (docs/BENCHMARKS.md).
pub const PROBES: usize = 16;
/// Cosine similarity of a photo keypoint to a landmark that makes it a vote (the search
/// matcher's own threshold is 0.75; a vote must be surer).
const VOTE_SIMILARITY: f32 = 0.8;
/// Photo keypoints whose similarities to a word's landmarks are computed at once ...
const VOTE_ROWS: usize = 256;
/// ... and landmarks: 4 MB of similarities at most, however many a word holds.
const VOTE_COLUMNS: usize = 4096;
/// Side of an offset bin, level pixels (see [`offset_bin`]): about what a heading 7.5 deg off
/// (half the search's step) or a scale 20% off shifts a keypoint 300 px from the photo's
/// centre. Within a window's blocks, chance votes scatter over ~640 px of offsets.
const OFFSET_BIN_PX: f32 = 64.0;

/// A window's place on its level: top-left block and size, in level pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowRect {
    /// Top-left corner.
    pub x0: f64,
    /// Top-left corner.
    pub y0: f64,
    /// Side.
    pub side: f64,
}

impl WindowRect {
    /// Whether level pixel (`x`, `y`) lies inside (left and top edges in, right and bottom out).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0..self.x0 + self.side).contains(&x) && (self.y0..self.y0 + self.side).contains(&y)
    }

    /// Whether the two share some area (not only an edge).
    pub fn overlaps(&self, other: &WindowRect) -> bool {
        self.x0 < other.x0 + other.side
            && other.x0 < self.x0 + self.side
            && self.y0 < other.y0 + other.side
            && other.y0 < self.y0 + self.side
    }
}

/// The retrieval index of one pyramid level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellIndex {
    /// Block side, level pixels.
    pub block_px: u32,
    /// Blocks across and down.
    pub cols: u32,
    /// Blocks down.
    pub rows: u32,
    /// Keypoint indices (into the level's features) of each block, row-major, best score
    /// first: block `b`'s are `members[starts[b]..starts[b + 1]]`.
    starts: Vec<u32>,
    members: Vec<u32>,
    /// Top-left block (column, row) of each window kept.
    windows: Vec<(u32, u32)>,
    /// Their VLAD vectors, row-major.
    vectors: Vec<f32>,
    /// Length of a vector.
    vector_len: usize,
    /// Every block's landmarks (keypoint indices) by word of the landmark vocabulary:
    /// word `w`'s are `landmarks[word_starts[w]..word_starts[w + 1]]`.
    word_starts: Vec<u32>,
    landmarks: Vec<u32>,
    /// Their descriptors in the same order, row-major: a word's are one slice.
    landmark_descriptors: Vec<f32>,
}

/// The map keypoints a photo is matched against, and the windows they came from.
#[derive(Debug, Clone)]
pub struct Shortlist {
    /// The shortlisted windows, most like the photo first.
    pub windows: Vec<WindowRect>,
    /// The keypoints of their blocks.
    pub features: Features,
}

impl CellIndex {
    /// Lists `features` (keypoints of a `width` x `height` level) by block, describes the
    /// windows holding at least `min_keypoints` with `codebook` and files each block's
    /// landmarks under their word of `vocabulary`.
    pub fn build(
        features: &Features,
        (width, height): (u32, u32),
        block_px: u32,
        min_keypoints: usize,
        codebook: &Codebook,
        vocabulary: &Codebook,
    ) -> Self {
        let grid = Grid::new((width, height), block_px);
        let Grid {
            block_px,
            cols,
            rows,
        } = grid;
        let lists = grid.lists(features);
        let sums: Vec<Vec<f32>> = lists
            .iter()
            .map(|m| codebook.residual_sums(features, m))
            .collect();
        let span = |n: u32| n.saturating_sub(WINDOW_BLOCKS - 1).max(1);
        let mut windows = Vec::new();
        let mut vectors = Vec::new();
        for r in 0..span(rows) {
            for c in 0..span(cols) {
                let blocks = window_blocks(c, r, cols, rows);
                let count: usize = blocks.iter().map(|&b| lists[b].len()).sum();
                if count < min_keypoints {
                    continue;
                }
                let mut sum = vec![0.0f32; codebook.vector_len()];
                for &b in &blocks {
                    sum.iter_mut().zip(&sums[b]).for_each(|(s, x)| *s += x);
                }
                windows.push((c, r));
                vectors.extend(codebook.normalise(sum));
            }
        }
        let (word_starts, landmarks) = file_by_word(features, &heads(&lists), vocabulary);
        let landmark_descriptors = descriptors_of(features, &landmarks);
        let (starts, members) = flatten(lists);
        Self {
            block_px,
            cols,
            rows,
            starts,
            members,
            windows,
            vectors,
            vector_len: codebook.vector_len(),
            word_starts,
            landmarks,
            landmark_descriptors,
        }
    }

    /// The landmarks of `features` (keypoints of a `width` x `height` level) in blocks of
    /// `block_px`, as [`CellIndex::build`] files them.
    pub fn landmarks_of(features: &Features, size: (u32, u32), block_px: u32) -> Vec<u32> {
        heads(&Grid::new(size, block_px).lists(features))
    }

    /// The blocks' layout.
    fn grid(&self) -> Grid {
        Grid {
            block_px: self.block_px,
            cols: self.cols,
            rows: self.rows,
        }
    }

    /// Windows described.
    pub fn windows(&self) -> usize {
        self.windows.len()
    }

    /// Landmarks filed.
    pub fn landmarks(&self) -> usize {
        self.landmarks.len()
    }

    /// Whether this index describes `features` with `codebook` and files its landmarks by
    /// `vocabulary` (a cache read back must): every list in range, the windows in order,
    /// and the landmarks exactly each block's first `LANDMARKS`, once each.
    pub fn fits(&self, features: &Features, codebook: &Codebook, vocabulary: &Codebook) -> bool {
        let blocks = self.cols.checked_mul(self.rows).map(|n| n as usize);
        codebook.dim > 0
            && codebook.dim == features.dim
            && vocabulary.dim == codebook.dim
            && codebook.centres.len() % codebook.dim == 0
            && self.vector_len == codebook.vector_len()
            && blocks.is_some_and(|n| runs(&self.starts, n, self.members.len()))
            && self.vectors.len() == self.windows.len() * self.vector_len
            && self.members.len() == features.len()
            && self.members.iter().all(|&i| (i as usize) < features.len())
            && self
                .windows
                .iter()
                .all(|&(c, r)| c < self.cols && r < self.rows)
            && self.windows.is_sorted_by(|a, b| (a.1, a.0) < (b.1, b.0))
            && runs(&self.word_starts, vocabulary.words(), self.landmarks.len())
            && self.landmark_descriptors.len() == self.landmarks.len() * features.dim
            && self.files_the_heads()
    }

    /// Whether the landmarks are the blocks' heads, each once (what bounds a look-up's
    /// work by the map's blocks). Only for lists already checked to be in range.
    fn files_the_heads(&self) -> bool {
        let mut head = vec![false; self.members.len()];
        let mut expected = 0;
        for b in 0..self.starts.len() - 1 {
            for &i in self.block(b).iter().take(LANDMARKS) {
                head[i as usize] = true;
                expected += 1;
            }
        }
        self.landmarks.len() == expected
            && self.landmarks.iter().all(|&i| {
                head.get_mut(i as usize)
                    .is_some_and(|h| std::mem::replace(h, false))
            })
    }

    /// Where window `w` lies.
    fn rect(&self, (c, r): (u32, u32)) -> WindowRect {
        WindowRect {
            x0: f64::from(c * self.block_px),
            y0: f64::from(r * self.block_px),
            side: f64::from(WINDOW_BLOCKS * self.block_px),
        }
    }

    /// The windows of `level_features` most like `query`, best first, until their blocks
    /// hold `budget` keypoints. `None` when the level has no more than `budget` keypoints in
    /// all (matching all of them costs less than choosing), `budget` is 0, or no window is
    /// described.
    ///
    /// Windows are ranked by the photo keypoints that find a close match among their blocks'
    /// landmarks *and agree on where the photo lies* (a coarse Hough vote,
    /// `consistent_votes`), then by the similarity of their VLAD vector to the photo's.
    /// VLAD alone, orderless, ranks look-alike textures (the same fields, a mirror image) close
    /// to the true place; the votes tell them apart. Counting every vote a window got let a
    /// look-alike's scattered chance votes outnumber a hard view's few true ones.
    pub fn shortlist(
        &self,
        codebook: &Codebook,
        vocabulary: &Codebook,
        level_features: &Features,
        query: &Features,
        budget: usize,
    ) -> Option<Shortlist> {
        if level_features.len() <= budget || self.windows.is_empty() {
            return None;
        }
        let q = codebook.describe(query);
        let vectors =
            ArrayView2::from_shape((self.windows.len(), self.vector_len), &self.vectors).ok()?;
        let scores = vectors.dot(&ArrayView1::from(&q));
        let votes = self.votes(vocabulary, level_features, query);
        // Only windows over a block with votes have any.
        let mut agreeing = vec![None; self.windows.len()];
        for &b in votes.keys() {
            let (c, r) = (b as u32 % self.cols, b as u32 / self.cols);
            for wr in r.saturating_sub(WINDOW_BLOCKS - 1)..=r {
                for wc in c.saturating_sub(WINDOW_BLOCKS - 1)..=c {
                    let Ok(w) = self
                        .windows
                        .binary_search_by_key(&(wr, wc), |&(c, r)| (r, c))
                    else {
                        continue;
                    };
                    agreeing[w].get_or_insert_with(|| {
                        let bins = window_blocks(wc, wr, self.cols, self.rows)
                            .into_iter()
                            .flat_map(|b| votes.get(&b).into_iter().flatten().copied());
                        consistent_votes(bins)
                    });
                }
            }
        }
        let agreeing: Vec<usize> = agreeing
            .into_iter()
            .map(Option::unwrap_or_default)
            .collect();

        let mut order: Vec<usize> = (0..self.windows.len()).collect();
        order.sort_by(|&a, &b| {
            agreeing[b]
                .cmp(&agreeing[a])
                .then(scores[b].total_cmp(&scores[a]))
        });

        let mut taken = vec![false; self.starts.len() - 1];
        let mut picked = Vec::new();
        let mut windows = Vec::new();
        for w in order {
            if picked.len() >= budget {
                break;
            }
            let (c, r) = self.windows[w];
            windows.push(self.rect((c, r)));
            for b in window_blocks(c, r, self.cols, self.rows) {
                if !std::mem::replace(&mut taken[b], true) {
                    picked.extend_from_slice(self.block(b));
                }
            }
        }
        let mut features = Features::empty(level_features.dim);
        for &i in &picked {
            features.push_from(level_features, i as usize);
        }
        Some(Shortlist { windows, features })
    }

    /// The cosine similarity of a photo's VLAD vector `q` to each window's, in window
    /// order: the part of a shortlist whose cost grows with the map's area. `None` when `q`
    /// was not made with this index's codebook.
    pub fn similarities(&self, q: &[f32]) -> Option<Vec<f32>> {
        let vectors =
            ArrayView2::from_shape((self.windows.len(), self.vector_len), &self.vectors).ok()?;
        (q.len() == self.vector_len).then(|| vectors.dot(&ArrayView1::from(q)).to_vec())
    }

    /// The keypoints of `features` (this index's level) within `radius_px` of `centre`:
    /// only the blocks the circle's box touches are read, so a prior's region costs the same
    /// on a map of any size.
    pub fn within(&self, features: &Features, centre: MapPx, radius_px: f64) -> Features {
        let side = f64::from(self.block_px);
        // Inclusive block range along one axis; empty when the circle misses the level.
        let span = |c: f64, n: u32| {
            let lo = ((c - radius_px) / side).floor().max(0.0) as i64;
            let hi = (((c + radius_px) / side).floor() as i64).min(i64::from(n) - 1);
            lo..=hi
        };
        let inside = crate::map_index::in_circle(centre, radius_px);
        let mut out = Features::empty(features.dim);
        for r in span(centre.y, self.rows) {
            for c in span(centre.x, self.cols) {
                for &i in self.block((r * i64::from(self.cols) + c) as usize) {
                    if inside(features.keypoints[i as usize]) {
                        out.push_from(features, i as usize);
                    }
                }
            }
        }
        out
    }

    /// Keypoint indices of block `b`, best score first.
    fn block(&self, b: usize) -> &[u32] {
        &self.members[self.starts[b] as usize..self.starts[b + 1] as usize]
    }

    /// Per block: the photo's keypoints whose nearest landmark (among those filed under
    /// their [`PROBES`] nearest words) is there, at a cosine similarity of at least
    /// [`VOTE_SIMILARITY`], as the offset bins of the photo placements they imply
    /// ([`offset_bin`]). The cost grows with the landmarks per word, not with the map.
    fn votes(
        &self,
        vocabulary: &Codebook,
        level_features: &Features,
        query: &Features,
    ) -> HashMap<usize, Vec<(i32, i32)>> {
        let mut votes: HashMap<usize, Vec<(i32, i32)>> = HashMap::new();
        let dim = level_features.dim;
        let Ok(photo) = ArrayView2::from_shape((query.len(), dim), &query.descriptors) else {
            return votes;
        };
        if query.is_empty()
            || query.dim != dim
            || vocabulary.dim != dim
            || self.word_starts.len() != vocabulary.words() + 1
        {
            return votes;
        }
        // The photo keypoints probing each word, then one product per word.
        let mut probing: Vec<Vec<u32>> = vec![Vec::new(); vocabulary.words()];
        for (i, words) in vocabulary.nearest_words(photo, PROBES).iter().enumerate() {
            words.iter().for_each(|&w| probing[w].push(i as u32));
        }
        let mut best = vec![(f32::MIN, 0u32); query.len()];
        for (w, photos) in probing.iter().enumerate() {
            let (a, b) = (
                self.word_starts[w] as usize,
                self.word_starts[w + 1] as usize,
            );
            if photos.is_empty() || a == b {
                continue;
            }
            let Ok(filed) =
                ArrayView2::from_shape((b - a, dim), &self.landmark_descriptors[a * dim..b * dim])
            else {
                continue;
            };
            // A word may hold a whole texture's landmarks: blocks of rows and columns keep
            // the similarities within VOTE_ROWS x VOTE_COLUMNS.
            for rows in photos.chunks(VOTE_ROWS) {
                let p = gather(query, rows);
                for (k, columns) in filed.axis_chunks_iter(Axis(0), VOTE_COLUMNS).enumerate() {
                    for (row, &i) in p.dot(&columns.t()).rows().into_iter().zip(rows) {
                        let best = &mut best[i as usize];
                        for (j, &s) in row.iter().enumerate() {
                            if s > best.0 {
                                *best = (s, self.landmarks[a + k * VOTE_COLUMNS + j]);
                            }
                        }
                    }
                }
            }
        }
        let grid = self.grid();
        for (i, &(s, landmark)) in best.iter().enumerate() {
            if s >= VOTE_SIMILARITY {
                let at = level_features.keypoints[landmark as usize];
                votes
                    .entry(grid.block_of(at))
                    .or_default()
                    .push(offset_bin(at, query.keypoints[i]));
            }
        }
        votes
    }
}

/// Whether `starts` cut a list of `len` into `count` runs: one more start than runs, from 0,
/// never decreasing, ending at `len`.
fn runs(starts: &[u32], count: usize, len: usize) -> bool {
    starts.len() == count + 1
        && starts.first() == Some(&0)
        && starts.is_sorted()
        && starts.last().is_some_and(|&e| e as usize == len)
}

/// How a level is cut into blocks.
#[derive(Clone, Copy)]
struct Grid {
    block_px: u32,
    cols: u32,
    rows: u32,
}

impl Grid {
    /// Blocks of `block_px` (at least 1) over a `width` x `height` level.
    fn new((width, height): (u32, u32), block_px: u32) -> Self {
        let block_px = block_px.max(1);
        Self {
            block_px,
            cols: width.div_ceil(block_px).max(1),
            rows: height.div_ceil(block_px).max(1),
        }
    }

    /// The keypoint indices of `features` in each block, row-major, best score first.
    fn lists(self, features: &Features) -> Vec<Vec<u32>> {
        let mut lists = vec![Vec::new(); (self.cols * self.rows) as usize];
        for (i, &k) in features.keypoints.iter().enumerate() {
            lists[self.block_of(k)].push(i as u32);
        }
        for list in &mut lists {
            list.sort_by(|&a, &b| {
                features.scores[b as usize].total_cmp(&features.scores[a as usize])
            });
        }
        lists
    }

    /// Row-major index of the block holding a keypoint (the edge blocks take what is beyond).
    fn block_of(self, [x, y]: [f32; 2]) -> usize {
        let c = ((x.max(0.0) as u32) / self.block_px).min(self.cols - 1);
        let r = ((y.max(0.0) as u32) / self.block_px).min(self.rows - 1);
        (r * self.cols + c) as usize
    }
}

/// Each block's landmarks: the head of its list (best first).
fn heads(lists: &[Vec<u32>]) -> Vec<u32> {
    lists
        .iter()
        .flat_map(|l| l.iter().take(LANDMARKS).copied())
        .collect()
}

/// The keypoints `ids` of `features` grouped by their nearest word of `vocabulary`: the
/// starts of each word's run (one more than words) and the runs.
fn file_by_word(features: &Features, ids: &[u32], vocabulary: &Codebook) -> (Vec<u32>, Vec<u32>) {
    let words = if vocabulary.dim == features.dim {
        let rows = gather(features, ids);
        vocabulary.nearest_words(rows.view(), 1)
    } else {
        Vec::new()
    };
    let mut by_word: Vec<Vec<u32>> = vec![Vec::new(); vocabulary.words()];
    for (&id, w) in ids.iter().zip(&words) {
        if let Some(&w) = w.first() {
            by_word[w].push(id);
        }
    }
    flatten(by_word)
}

/// Groups laid end to end: the start of each (one more than groups, see [`runs`]) and the
/// whole.
fn flatten(groups: Vec<Vec<u32>>) -> (Vec<u32>, Vec<u32>) {
    let mut starts = Vec::with_capacity(groups.len() + 1);
    let mut flat = Vec::with_capacity(groups.iter().map(Vec::len).sum());
    for group in groups {
        starts.push(flat.len() as u32);
        flat.extend(group);
    }
    starts.push(flat.len() as u32);
    (starts, flat)
}

/// The descriptors of the keypoints `ids` of `features`, row-major.
pub(super) fn descriptors_of(features: &Features, ids: &[u32]) -> Vec<f32> {
    ids.iter()
        .flat_map(|&i| features.descriptor(i as usize).iter().copied())
        .collect()
}

/// The descriptors of the keypoints `ids` of `features`, one row each.
fn gather(features: &Features, ids: &[u32]) -> Array2<f32> {
    let flat = descriptors_of(features, ids);
    let dim = features.dim;
    Array2::from_shape_vec((flat.len().checked_div(dim).unwrap_or(0), dim), flat)
        .expect("whole descriptors")
}

/// The bin, [`OFFSET_BIN_PX`] on a side, of the offset from a photo keypoint to the map
/// keypoint it resembles. The photo is normalised to the level's scale and the heading tried,
/// so its true pairs share one offset, give or take what a wrong heading, scale or tilt
/// shifts; chance pairs scatter.
pub(crate) fn offset_bin(map: [f32; 2], photo: [f32; 2]) -> (i32, i32) {
    let bin = |m: f32, p: f32| ((m - p) / OFFSET_BIN_PX).floor() as i32;
    (bin(map[0], photo[0]), bin(map[1], photo[1]))
}

/// The most votes whose offset bins fall within one 2 x 2 group of bins: the placement most
/// of them agree on (a group, so that a bin boundary does not split a cluster).
pub(crate) fn consistent_votes(bins: impl Iterator<Item = (i32, i32)>) -> usize {
    let mut groups: HashMap<(i32, i32), usize> = HashMap::new();
    for (x, y) in bins {
        for group in [(x, y), (x - 1, y), (x, y - 1), (x - 1, y - 1)] {
            *groups.entry(group).or_default() += 1;
        }
    }
    groups.into_values().max().unwrap_or(0)
}

/// Row-major indices of the blocks of the window whose top-left block is (`c`, `r`).
fn window_blocks(c: u32, r: u32, cols: u32, rows: u32) -> Vec<usize> {
    (r..(r + WINDOW_BLOCKS).min(rows))
        .flat_map(|y| (c..(c + WINDOW_BLOCKS).min(cols)).map(move |x| (y * cols + x) as usize))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4 x 4-block level (block 100 px) whose blocks each hold 30 keypoints of their own
    /// texture: descriptor `axis` of 8, chosen by the block.
    fn level() -> (Features, Codebook) {
        let mut f = Features::empty(8);
        for r in 0..4u32 {
            for c in 0..4u32 {
                let axis = ((r * 4 + c) % 8) as usize;
                for i in 0..30 {
                    let mut d = [0.02 * (i % 5) as f32; 8];
                    d[axis] = if (r * 4 + c) < 8 { 1.0 } else { -1.0 };
                    let n = d.iter().map(|x| x * x).sum::<f32>().sqrt();
                    f.keypoints.push([
                        (c * 100 + 3 * i) as f32 + 1.0,
                        (r * 100 + 3 * i) as f32 + 1.0,
                    ]);
                    f.scores.push(1.0);
                    f.descriptors.extend(d.map(|x| x / n));
                }
            }
        }
        let book = Codebook::train(&f.descriptors, 8, 16, 10).unwrap();
        (f, book)
    }

    #[test]
    fn a_photo_of_one_place_shortlists_the_windows_there_first() {
        let (f, book) = level();
        let cells = CellIndex::build(&f, (400, 400), 100, 10, &book, &book);
        assert_eq!((cells.cols, cells.rows, cells.windows()), (4, 4, 9));
        assert!(cells.fits(&f, &book, &book));
        // The photo shows the four blocks of the bottom-right window.
        let query = f.filter(|_, [x, y]| x >= 200.0 && y >= 200.0);
        let list = cells.shortlist(&book, &book, &f, &query, 120).unwrap();
        let first = list.windows[0];
        assert_eq!((first.x0, first.y0, first.side), (200.0, 200.0, 200.0));
        // One window's four blocks hold the budget.
        assert_eq!(list.windows.len(), 1);
        assert_eq!(list.features.len(), 120);
        let inside = |v: f32, lo: f64| (lo..lo + first.side).contains(&f64::from(v));
        assert!(list
            .features
            .keypoints
            .iter()
            .all(|&[x, y]| inside(x, first.x0) && inside(y, first.y0)));
        // A larger budget takes the next windows, each block once.
        let list = cells.shortlist(&book, &book, &f, &query, 300).unwrap();
        assert!(list.features.len() >= 300 && list.features.len() <= f.len());
        let mut seen = list.features.keypoints.clone();
        seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
        seen.dedup();
        assert_eq!(seen.len(), list.features.len());
        // A level no larger than the budget is matched whole.
        assert!(cells.shortlist(&book, &book, &f, &query, f.len()).is_none());
    }

    #[test]
    fn a_look_alike_with_more_but_scattered_votes_ranks_below_the_true_place() {
        // One-hot descriptors: keypoint `i` resembles only keypoints with the same `i`.
        let one_hot = |i: usize| {
            let mut d = vec![0.0f32; 64];
            d[i] = 1.0;
            d
        };
        let spread = |i: usize| [(i * 37 % 190) as f32 + 5.0, (i * 71 % 190) as f32 + 5.0];
        let mut level = Features::empty(64);
        let mut photo = Features::empty(64);
        for i in 0..40 {
            let at = spread(i);
            // The true place (0..15) lies at (600, 200) + the photo's layout; the look-alike
            // (15..40) in the top-left window, laid out otherwise.
            let map = if i < 15 {
                [at[0] + 600.0, at[1] + 200.0]
            } else {
                spread(i * 7 + 3)
            };
            level.keypoints.push(map);
            level.scores.push(1.0);
            level.descriptors.extend(one_hot(i));
            photo.keypoints.push(at);
            photo.scores.push(1.0);
            photo.descriptors.extend(one_hot(i));
        }
        let book = Codebook::train(&level.descriptors, 64, 8, 5).unwrap();
        let cells = CellIndex::build(&level, (800, 400), 100, 1, &book, &book);
        let list = cells.shortlist(&book, &book, &level, &photo, 10).unwrap();
        // 25 votes for the look-alike, 15 for the true place: only the 15 agree.
        let first = list.windows[0];
        assert_eq!((first.x0, first.y0), (600.0, 200.0), "{:?}", list.windows);
    }

    #[test]
    fn the_landmark_look_up_finds_the_place_among_hundreds_of_windows() {
        use rand::rngs::SmallRng;
        use rand::{Rng, SeedableRng};
        let mut rng = SmallRng::seed_from_u64(3);
        // `d` moved by `noise` at random, to unit length.
        let mut unit = |d: &[f32], noise: f32| {
            let v: Vec<f32> = d
                .iter()
                .map(|x| x + noise * (rng.random::<f32>() - 0.5))
                .collect();
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
        };
        // 20 x 20 blocks of 100 px (361 windows), 40 keypoints each (the first 32 by score
        // are its landmarks), random descriptors.
        let mut level = Features::empty(16);
        for i in 0..400 * 40 {
            let (b, k) = (i / 40, i % 40);
            let (c, r) = ((b % 20) as f32, (b / 20) as f32);
            level.keypoints.push([
                c * 100.0 + (k * 37 % 97) as f32,
                r * 100.0 + (k * 53 % 97) as f32,
            ]);
            level.scores.push(1.0 - k as f32 / 64.0);
            level.descriptors.extend(unit(&[0.0; 16], 1.0));
        }
        let book = Codebook::train(&level.descriptors, 16, 16, 5).unwrap();
        let vocabulary = Codebook::train(&level.descriptors, 16, 64, 5).unwrap();
        let cells = CellIndex::build(&level, (2000, 2000), 100, 10, &book, &vocabulary);
        assert_eq!(cells.windows(), 361);
        assert_eq!(cells.landmarks(), 400 * LANDMARKS);
        assert!(cells.fits(&level, &book, &vocabulary));
        // The photo: the window at blocks (13, 7)..(14, 8), moved and its descriptors perturbed.
        let mut photo = Features::empty(16);
        for i in 0..level.len() {
            let [x, y] = level.keypoints[i];
            if (1300.0..1500.0).contains(&x) && (700.0..900.0).contains(&y) {
                photo.keypoints.push([x - 1250.0, y - 680.0]);
                photo.scores.push(1.0);
                photo.descriptors.extend(unit(level.descriptor(i), 0.1));
            }
        }
        // Nearly every photo keypoint finds its own landmark through a few of 64 words.
        let votes = cells.votes(&vocabulary, &level, &photo);
        let home: usize = [153, 154, 173, 174].iter().map(|b| votes[b].len()).sum();
        assert!(
            home * 10 >= 4 * LANDMARKS * 9,
            "{home} of {}",
            4 * LANDMARKS
        );
        let list = cells
            .shortlist(&book, &vocabulary, &level, &photo, 120)
            .unwrap();
        let first = list.windows[0];
        assert_eq!((first.x0, first.y0), (1300.0, 700.0), "{:?}", list.windows);
        // A vocabulary of another size does not fit the filing, nor does a filing that is
        // not each block's landmarks once each (a cache must not make a look-up unbounded).
        let other = Codebook::train(&level.descriptors, 16, 32, 5).unwrap();
        assert!(!cells.fits(&level, &book, &other));
        let broken = |f: &dyn Fn(&mut CellIndex)| {
            let mut c = cells.clone();
            f(&mut c);
            c.fits(&level, &book, &vocabulary)
        };
        assert!(broken(&|_| {}));
        assert!(!broken(&|c| c.landmarks[5] = c.landmarks[4]));
        assert!(!broken(&|c| c.landmarks[0] = c.members[35]));
        assert!(!broken(&|c| c.landmarks[0] = u32::MAX));
        assert!(!broken(&|c| {
            c.landmarks.extend(c.landmarks.clone());
            *c.word_starts.last_mut().unwrap() = c.landmarks.len() as u32;
        }));
        assert!(!broken(&|c| c.word_starts.swap(3, 4)));
        assert!(!broken(&|c| {
            c.landmark_descriptors.pop();
        }));
        assert!(!broken(&|c| c.windows.swap(0, 1)));
    }

    #[test]
    fn votes_count_only_where_they_agree_on_one_placement() {
        // 12 true pairs: the photo lies 1000 px right and 500 px down, give or take 20 px,
        // split over a bin boundary.
        let truth = (0..12).map(|i| {
            let p = [(i * 37 % 300) as f32, (i * 53 % 200) as f32];
            let jitter = (i % 3) as f32 * 10.0 - 10.0;
            offset_bin([p[0] + 1000.0 + jitter, p[1] + 500.0 - jitter], p)
        });
        assert_eq!(consistent_votes(truth.clone()), 12);
        // 40 chance pairs of a look-alike: the same photo points, landmarks anywhere in a
        // 640-px window.
        let chance = (0..40).map(|i| {
            let p = [(i * 37 % 300) as f32, (i * 53 % 200) as f32];
            offset_bin([(i * 151 % 640) as f32, (i * 97 % 640) as f32], p)
        });
        let scattered = consistent_votes(chance.clone());
        assert!(scattered < 12, "{scattered} chance votes agree");
        // Both in one window: the agreeing ones decide.
        assert!(consistent_votes(truth.chain(chance)) >= 12);
        assert_eq!(consistent_votes(std::iter::empty()), 0);
    }

    #[test]
    fn a_region_reads_only_its_blocks_and_finds_every_keypoint_in_it() {
        let (f, book) = level();
        let cells = CellIndex::build(&f, (400, 400), 100, 10, &book, &book);
        let sorted = |f: Features| {
            let mut k = f.keypoints;
            k.sort_by(|a, b| a.partial_cmp(b).unwrap());
            k
        };
        for (x, y, r) in [
            (150.0, 150.0, 60.0),
            (0.0, 0.0, 30.0),
            (390.0, 20.0, 250.0),
            (-50.0, 200.0, 80.0),
            (200.0, 200.0, 1e9),
            (900.0, 900.0, 10.0),
        ] {
            let centre = MapPx { x, y };
            let r2 = (r * r) as f32;
            let all =
                f.filter(|_, [kx, ky]| (kx - x as f32).powi(2) + (ky - y as f32).powi(2) <= r2);
            assert_eq!(
                sorted(cells.within(&f, centre, r)),
                sorted(all),
                "{x} {y} {r}"
            );
        }
    }

    #[test]
    fn empty_windows_are_not_described_and_a_mismatched_index_does_not_fit() {
        let (f, book) = level();
        // Only the top-left block's keypoints: just the one window over it.
        let corner = f.filter(|_, [x, y]| x < 100.0 && y < 100.0);
        let cells = CellIndex::build(&corner, (400, 400), 100, 10, &book, &book);
        assert_eq!(cells.windows(), 1);
        assert!(!cells.fits(&f, &book, &book));
        let other = Codebook::train(&f.descriptors, 8, 4, 5).unwrap();
        assert!(!cells.fits(&corner, &other, &other));
        // A level smaller than a window still has one.
        let tiny = CellIndex::build(&corner, (50, 60), 100, 10, &book, &book);
        assert_eq!((tiny.cols, tiny.rows, tiny.windows()), (1, 1, 1));
    }
}
