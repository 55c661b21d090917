//! The seam between the pipeline and a registration method: given a normalised photo and a
//! map region, produce point pairs for RANSAC. Deep features ([`DeepFeatures`], the default)
//! and the template-matching baseline ([`crate::template::TemplateMatching`]) both implement
//! [`Method`], so they run through the same geometry, checks and report.

use std::borrow::Cow;
use std::cmp::Reverse;
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Point2;

use crate::features::{Extractor, Features};
use crate::geometry::PointPair;
use crate::map::MapPx;
use crate::map_index::{in_circle, MapIndex};
use crate::matching::{Match, Matcher, Places};
use crate::photo::NormalisedPhoto;
use crate::retrieval::cells::{consistent_votes, offset_bin};
use crate::retrieval::WindowRect;
use crate::EngineError;

/// Keypoints nearer than this to the photo's edge (normalised pixels) are dropped: the rotated
/// border of a normalised photo is an artificial edge.
const PHOTO_EDGE_MARGIN_PX: f64 = 6.0;

/// Part of the map to search, in the pixels of the pyramid level searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    /// Centre.
    pub centre: MapPx,
    /// Radius.
    pub radius_px: f64,
}

/// Which keypoints of a level a photo is matched against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scope {
    /// Those within a region (around a prior).
    Region(Region),
    /// Those within the region of a place found, at the heading found there: the map's own
    /// keypoints only, without the level's turned copies (the refinement's).
    Place(Region),
    /// Those of the windows the map's retrieval index finds most like the photo, about
    /// `keypoints` of them; all of the level when it has no more than that, or when the map
    /// has no retrieval index. A method without features of its own searches all of it.
    Shortlist {
        /// Map keypoints matched at most (a window's more).
        keypoints: usize,
    },
    /// All of the level, place by place: the level is cut into square blocks `block_px` on
    /// a side (about a photo's reach), each block with its neighbours is a place, and the
    /// photo is matched within each place on its own, as a prior's region would be; the
    /// places whose pairs agree most on one placement are fitted. A search's last resort,
    /// when retrieval shortlisted no place a fit could be found in.
    Sweep {
        /// Side of a block, level pixels.
        block_px: f64,
    },
}

/// Point pairs between a normalised photo and the map.
#[derive(Debug, Clone, Default)]
pub struct Correspondences {
    /// Photo (normalised pixels) to map (mosaic pixels) pairs with matcher weights, of one
    /// place: the region, the whole level or the shortlist's best.
    pub pairs: Vec<PointPair>,
    /// The pairs of the shortlist's other places (groups of overlapping windows), each
    /// matched on its own: pooled into one mutual-nearest-neighbour match, a look-alike's
    /// keypoints would take the true place's nearest neighbours.
    pub rivals: Vec<Vec<PointPair>>,
    /// How many distinctive points the photo had (to tell a textureless photo from a miss).
    pub photo_points: usize,
    /// Time spent on the photo's features.
    pub extract: Duration,
    /// Time spent choosing the map keypoints of the scope (a region's, a shortlist's).
    pub retrieve: Duration,
    /// Time spent matching them to the map.
    pub matching: Duration,
    /// The windows shortlisted, best first (empty for a region or a whole level).
    pub shortlist: Vec<WindowRect>,
}

/// A photo-to-map registration method.
pub trait Method: Send + Sync {
    /// Name for reports, e.g. `"xfeat+mnn"`.
    fn name(&self) -> String;
    /// How many levels of the map's pyramid (finest first) the method can match at.
    fn levels(&self) -> usize;
    /// Heading errors, degrees, that one match at `level` covers besides none (the map's
    /// turned copies there, [`crate::map_index::Level::turns`]): the search need not try
    /// those offsets from the compass as attempts of their own.
    fn turns(&self, _level: usize) -> Vec<f64> {
        Vec::new()
    }
    /// Pairs between `photo` and pyramid level `level` of the map within `scope`; map
    /// points are in that level's pixels.
    fn correspond(
        &self,
        photo: &NormalisedPhoto,
        level: usize,
        scope: Scope,
    ) -> Result<Correspondences, EngineError>;
}

/// Above this many map keypoints in the region a learned matcher costs seconds on a CPU;
/// the cheap matcher searches and the learned one only works on the refinement region.
const LEARNED_MAX_TRAIN: usize = 3000;

/// Places of a sweep ([`Scope::Sweep`]) fitted: those whose pairs agree most on one offset
/// (with 8 a hard photo whose true place ranked lower was lost; fitting all ~100 places of
/// the WildNav map's finest level cost 100-200 ms more a photo for none).
const SWEEP_FITTED: usize = 24;

/// A photo matched within a place (the refinement's region, a few thousand map keypoints)
/// keeps this many times its keypoints: the extra, weaker ones add true pairs there without
/// a shortlist's look-alikes to take their nearest neighbours, at the cost of one small
/// match (hard sets of 7 seeds: one fix more, easy set unchanged, docs/BENCHMARKS.md).
const PLACE_KEYPOINTS_FACTOR: usize = 2;

/// Deep local features matched against the prebuilt map index.
pub struct DeepFeatures {
    extractor: Box<dyn Extractor>,
    matcher: Box<dyn Matcher>,
    learned: Option<Box<dyn Matcher>>,
    index: Arc<MapIndex>,
    max_keypoints: usize,
}

impl DeepFeatures {
    /// Uses `extractor` on photos (at most `max_keypoints` each, more within a place) and
    /// `matcher` against `index`, which must have been built with the same extractor. A
    /// `learned` matcher, when given, replaces `matcher` on regions small enough for it.
    pub fn new(
        extractor: Box<dyn Extractor>,
        matcher: Box<dyn Matcher>,
        learned: Option<Box<dyn Matcher>>,
        index: Arc<MapIndex>,
        max_keypoints: usize,
    ) -> Result<Self, EngineError> {
        if index.model_id != extractor.model_id() {
            return Err(EngineError::Invalid(format!(
                "map index was built with {} ({}), not {}; rebuild it",
                index.extractor,
                index.model_id,
                extractor.name()
            )));
        }
        Ok(Self {
            extractor,
            matcher,
            learned,
            index,
            max_keypoints,
        })
    }
}

impl Method for DeepFeatures {
    fn name(&self) -> String {
        match &self.learned {
            Some(l) => format!(
                "{}+{}/{}",
                self.extractor.name(),
                self.matcher.name(),
                l.name()
            ),
            None => format!("{}+{}", self.extractor.name(), self.matcher.name()),
        }
    }

    fn levels(&self) -> usize {
        self.index.levels.len()
    }

    fn turns(&self, level: usize) -> Vec<f64> {
        self.index
            .levels
            .get(level)
            .map_or_else(Vec::new, |l| l.turns.iter().map(|t| t.degrees).collect())
    }

    fn correspond(
        &self,
        photo: &NormalisedPhoto,
        level_i: usize,
        scope: Scope,
    ) -> Result<Correspondences, EngineError> {
        let level = &self.index.levels[level_i];
        let t = Instant::now();
        let budget = match scope {
            Scope::Place(_) => PLACE_KEYPOINTS_FACTOR * self.max_keypoints,
            _ => self.max_keypoints,
        };
        let raw = self.extractor.extract(&photo.image, budget)?;
        let query = raw.filter(|_, [x, y]| {
            photo.on_photo(
                Point2::new(f64::from(x), f64::from(y)),
                PHOTO_EDGE_MARGIN_PX,
            )
        });
        let extract = t.elapsed();

        let t = Instant::now();
        // A whole level is borrowed; only a region or a shortlist is copied out.
        let (train, shortlist) = match scope {
            Scope::Region(r) | Scope::Place(r) => (
                Cow::Owned(self.index.within(level_i, r.centre, r.radius_px)),
                Vec::new(),
            ),
            Scope::Sweep { .. } => (Cow::Borrowed(&level.features), Vec::new()),
            Scope::Shortlist { keypoints } => match self
                .index
                .retrieval
                .as_ref()
                .and_then(|r| r.shortlist(level_i, &level.features, &query, keypoints))
            {
                Some(list) => (Cow::Owned(list.features), list.windows),
                None => (Cow::Borrowed(&level.features), Vec::new()),
            },
        };
        // The level's turned copies within the same scope join the match; a place's own
        // keypoints only for the refinement and a sweep, which look at the heading tried.
        let own_only = matches!(scope, Scope::Place(_) | Scope::Sweep { .. });
        let train = if level.turns.is_empty() || own_only {
            train
        } else {
            let in_region = match scope {
                Scope::Region(r) | Scope::Place(r) => Some(in_circle(r.centre, r.radius_px)),
                Scope::Shortlist { .. } | Scope::Sweep { .. } => None,
            };
            let keep = |p @ [x, y]: [f32; 2]| match &in_region {
                Some(inside) => inside(p),
                None => {
                    shortlist.is_empty()
                        || shortlist
                            .iter()
                            .any(|w| w.contains(f64::from(x), f64::from(y)))
                }
            };
            let mut all = train.into_owned();
            for turn in &level.turns {
                let f = &turn.features;
                for (i, &p) in f.keypoints.iter().enumerate() {
                    if keep(p) {
                        all.push_from(f, i);
                    }
                }
            }
            Cow::Owned(all)
        };
        let retrieve = t.elapsed();
        let t = Instant::now();
        let size = photo.image.dimensions();
        let map_size = (level.georef.width, level.georef.height);
        let mut places = match scope {
            Scope::Sweep { block_px } => self.sweep(&query, size, &train, map_size, block_px)?,
            _ => places(&train, &shortlist)
                .iter()
                .map(|place| self.pairs(&query, size, place, map_size))
                .collect::<Result<Vec<_>, _>>()?,
        }
        .into_iter();
        let pairs = places.next().unwrap_or_default();
        Ok(Correspondences {
            pairs,
            rivals: places.collect(),
            photo_points: query.len(),
            extract,
            retrieve,
            matching: t.elapsed(),
            shortlist,
        })
    }
}

impl DeepFeatures {
    /// The pairs of a sweep's places ([`Scope::Sweep`]) of `train`, a whole level
    /// `map_size` large, the most consistent first, at most [`SWEEP_FITTED`] of them.
    fn sweep(
        &self,
        query: &Features,
        size: (u32, u32),
        train: &Features,
        map_size: (u32, u32),
        block_px: f64,
    ) -> Result<Vec<Vec<PointPair>>, EngineError> {
        let places = sweep_places(train, map_size, block_px);
        let matched = self
            .matcher
            .match_places(query, size, train, map_size, &places)?;
        let mut ranked: Vec<(usize, Vec<Match>)> = matched
            .into_iter()
            .map(|m| {
                let agree = consistent_votes(m.iter().map(|m| {
                    offset_bin(
                        train.keypoints[m.train as usize],
                        query.keypoints[m.query as usize],
                    )
                }));
                (agree, m)
            })
            .collect();
        // Stable: equally consistent places stay in block order.
        ranked.sort_by_key(|(agree, _)| Reverse(*agree));
        Ok(ranked
            .into_iter()
            .take(SWEEP_FITTED)
            .map(|(_, m)| to_pairs(&m, query, train))
            .collect())
    }

    /// Pairs between the photo's `query` keypoints (of a `size` image) and `train`, map
    /// keypoints of a level `map_size` large.
    fn pairs(
        &self,
        query: &Features,
        size: (u32, u32),
        train: &Features,
        map_size: (u32, u32),
    ) -> Result<Vec<PointPair>, EngineError> {
        let matches = match &self.learned {
            _ if train.is_empty() => Vec::new(),
            Some(learned) if train.len() <= LEARNED_MAX_TRAIN => {
                // Learned matchers normalise positions by the image size: give them the region
                // as its own image, not the whole mosaic.
                let (x0, y0) = train
                    .keypoints
                    .iter()
                    .fold((f32::MAX, f32::MAX), |(x, y), k| (x.min(k[0]), y.min(k[1])));
                let (x1, y1) = train
                    .keypoints
                    .iter()
                    .fold((f32::MIN, f32::MIN), |(x, y), k| (x.max(k[0]), y.max(k[1])));
                let mut local = train.clone();
                local
                    .keypoints
                    .iter_mut()
                    .for_each(|k| *k = [k[0] - x0, k[1] - y0]);
                let region_size = ((x1 - x0).ceil() as u32 + 1, (y1 - y0).ceil() as u32 + 1);
                learned.match_features(query, size, &local, region_size)?
            }
            _ => self.matcher.match_features(query, size, train, map_size)?,
        };
        Ok(to_pairs(&matches, query, train))
    }
}

/// `matches` of `query` in `train` as point pairs weighted by the matcher's score.
fn to_pairs(matches: &[Match], query: &Features, train: &Features) -> Vec<PointPair> {
    matches
        .iter()
        .map(|m| {
            let [px, py] = query.keypoints[m.query as usize];
            let [mx, my] = train.keypoints[m.train as usize];
            PointPair {
                photo: Point2::new(f64::from(px), f64::from(py)),
                map: Point2::new(f64::from(mx), f64::from(my)),
                weight: f64::from(m.score),
            }
        })
        .collect()
}

/// A level's keypoints `train` (of a `map_size` level) in square blocks `block_px` on a side,
/// and a place for each block holding keypoints: it with its 8 neighbours, so that a
/// footprint up to two blocks across lies whole within some place.
fn sweep_places(train: &Features, map_size: (u32, u32), block_px: f64) -> Places {
    let block = block_px.max(1.0);
    let cols = (f64::from(map_size.0) / block).ceil().max(1.0) as usize;
    let rows = (f64::from(map_size.1) / block).ceil().max(1.0) as usize;
    let cell = |v: f32, n: usize| ((f64::from(v) / block).floor().max(0.0) as usize).min(n - 1);
    let group_of: Vec<u32> = train
        .keypoints
        .iter()
        .map(|&[x, y]| (cell(y, rows) * cols + cell(x, cols)) as u32)
        .collect();
    let mut held = vec![false; cols * rows];
    group_of.iter().for_each(|&g| held[g as usize] = true);
    // On a level three blocks across or less every block's place is the same: one is fitted.
    let mut seen = std::collections::HashSet::new();
    let places = (0..cols * rows)
        .filter(|&b| held[b])
        .map(|b| {
            let (c, r) = (b % cols, b / cols);
            (r.saturating_sub(1)..(r + 2).min(rows))
                .flat_map(|y| (c.saturating_sub(1)..(c + 2).min(cols)).map(move |x| y * cols + x))
                .filter(|&g| held[g])
                .map(|g| g as u32)
                .collect::<Vec<u32>>()
        })
        .filter(|p| seen.insert(p.clone()))
        .collect();
    Places {
        group_of,
        groups: cols * rows,
        places,
    }
}

/// `train` split by place: one per group of overlapping `windows` (a group's keypoints are
/// those in its windows), the best window's first; all of `train` as one when no windows are
/// given. Keypoints of the shortlist outside every window form a last place.
fn places<'a>(train: &'a Features, windows: &[WindowRect]) -> Vec<Cow<'a, Features>> {
    if windows.is_empty() {
        return vec![Cow::Borrowed(train)];
    }
    // Groups by union of overlapping windows (union-find over a few dozen windows: too small
    // to take a graph crate into the engine); a group is named by its best window.
    let mut group: Vec<usize> = (0..windows.len()).collect();
    fn root(group: &mut [usize], mut i: usize) -> usize {
        while group[i] != i {
            group[i] = group[group[i]];
            i = group[i];
        }
        i
    }
    for i in 0..windows.len() {
        for j in 0..i {
            if windows[i].overlaps(&windows[j]) {
                let (ri, rj) = (root(&mut group, i), root(&mut group, j));
                group[ri.max(rj)] = ri.min(rj);
            }
        }
    }
    let roots: Vec<usize> = (0..windows.len()).map(|i| root(&mut group, i)).collect();
    let mut order = roots.clone();
    order.sort_unstable();
    order.dedup();
    let mut out = vec![Features::empty(train.dim); order.len() + 1];
    for (k, &[x, y]) in train.keypoints.iter().enumerate() {
        let (x, y) = (f64::from(x), f64::from(y));
        let place = windows
            .iter()
            .position(|w| w.contains(x, y))
            .map_or(order.len(), |i| order.partition_point(|&r| r < roots[i]));
        out[place].push_from(train, k);
    }
    out.into_iter()
        .filter(|f| !f.is_empty())
        .map(Cow::Owned)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn features(points: &[[f32; 2]]) -> Features {
        let mut f = Features::empty(2);
        for &p in points {
            f.keypoints.push(p);
            f.scores.push(1.0);
            f.descriptors.extend_from_slice(&[1.0, 0.0]);
        }
        f
    }

    fn window(x0: f64, y0: f64) -> WindowRect {
        WindowRect {
            x0,
            y0,
            side: 100.0,
        }
    }

    #[test]
    fn overlapping_windows_are_one_place_the_best_first_and_strays_last() {
        // Windows ranked 0..3: 0 and 2 overlap (one place), 1 is far, 3 touches 1 only at an
        // edge (its own place).
        let windows = [
            window(1000.0, 0.0),
            window(0.0, 0.0),
            window(1050.0, 50.0),
            window(100.0, 0.0),
        ];
        let train = features(&[
            [10.0, 10.0],     // window 1
            [1010.0, 10.0],   // window 0
            [1140.0, 140.0],  // window 2 only: window 0's place
            [150.0, 50.0],    // window 3
            [5000.0, 5000.0], // in none
        ]);
        let found = places(&train, &windows);
        let kps: Vec<&[[f32; 2]]> = found.iter().map(|p| p.keypoints.as_slice()).collect();
        assert_eq!(
            kps,
            [
                &[[1010.0, 10.0], [1140.0, 140.0]][..],
                &[[10.0, 10.0]][..],
                &[[150.0, 50.0]][..],
                &[[5000.0, 5000.0]][..],
            ]
        );
        assert_eq!(found[0].descriptors.len(), 4);
    }

    #[test]
    fn a_sweep_holds_every_footprint_two_blocks_wide_whole_in_some_place() {
        // A 1000 x 700 level of 100-px blocks, a keypoint every 25 px but for an empty
        // band of blocks (x 400-500), which makes no place of its own.
        let points: Vec<[f32; 2]> = (0..40)
            .flat_map(|i| (0..28).map(move |j| [i as f32 * 25.0 + 3.0, j as f32 * 25.0 + 3.0]))
            .filter(|p| !(400.0..500.0).contains(&p[0]))
            .collect();
        let train = features(&points);
        let places = sweep_places(&train, (1000, 700), 100.0);
        assert_eq!(places.groups, 70);
        assert_eq!(places.places.len(), 63);
        assert!(places.places.iter().all(|p| (4..=9).contains(&p.len())));
        for (k, &[x, y]) in train.keypoints.iter().enumerate() {
            let g = places.group_of[k] as usize;
            assert_eq!(
                (g % 10, g / 10),
                ((x / 100.0) as usize, (y / 100.0) as usize)
            );
        }
        // A footprint of radius 100 px anywhere: all its keypoints share a place.
        for (cx, cy) in [
            (150.0, 150.0),
            (333.0, 420.0),
            (890.0, 90.0),
            (620.0, 600.0),
        ] {
            let inside: Vec<u32> = train
                .keypoints
                .iter()
                .enumerate()
                .filter(|(_, p)| (p[0] - cx).hypot(p[1] - cy) <= 100.0)
                .map(|(k, _)| places.group_of[k])
                .collect();
            assert!(
                places
                    .places
                    .iter()
                    .any(|p| inside.iter().all(|g| p.contains(g))),
                "{cx},{cy}"
            );
        }
    }

    #[test]
    fn without_windows_the_keypoints_are_one_place_borrowed() {
        let train = features(&[[1.0, 2.0], [3.0, 4.0]]);
        let found = places(&train, &[]);
        assert_eq!(found.len(), 1);
        assert!(matches!(found[0], Cow::Borrowed(_)));
        let none = Features::empty(2);
        assert!(places(&none, &[window(0.0, 0.0)]).is_empty());
    }
}
