//! The localizability layer: how well a photo can be fixed at each place of the map, rated
//! once from the map's own features (the WildNav thesis' future work: knowing beforehand
//! where a fix is possible, to plan paths).
//!
//! The map is cut into square cells of about [`LocalizabilityParams::cell_m`] on a grid
//! aligned with the finest level's mosaic ([`CellGrid`]). Each cell with imagery is rated
//! from the keypoints of one pyramid level ([`LocalizabilityParams::level`]):
//! - **texture**: the keypoints' score mass against the cell's nominal share of the level's
//!   keypoints, each at [`LocalizabilityParams::reference_score`]. Extraction keeps the best
//!   keypoints of each window, so water, bare fields or a uniform canopy get few, and weak;
//! - **distinctiveness**: the share of the cell's strongest keypoints that no keypoint far
//!   away (beyond [`LocalizabilityParams::far_m`], where a match means a wrong fix)
//!   resembles as closely as a true photo match does ([`LocalizabilityParams::max_far_similarity`]).
//!   Such a far keypoint would win the matcher's mutual-nearest test against the true one:
//!   repeated patterns (crop rows, a forest seen again elsewhere) fail it.
//!
//! A cell's own rating is texture x distinctiveness (a photo needs keypoints that are there
//! *and* that point to one place). A photo sees its footprint, not the cell under it, so a
//! cell's score is the mean own rating of the cells with imagery around it
//! ([`LocalizabilityParams::footprint_m`]), classed [`CellClass::Good`] / `Fair` / `Poor`.
//! Cells (almost) without imagery are [`CellClass::NoImagery`], not poor: there is nothing
//! to rate.
//!
//! Cost: each cell's strongest keypoints (at most `queries_per_cell`) against a fixed random
//! sample of the level's keypoints (at most `far_sample`), by blocks of one matrix product
//! as in `matching::mnn`: linear in map area, bounded memory per thread.

use std::fmt;

use image::GrayImage;
use ndarray::{Array2, ArrayView2};
use rand::rngs::SmallRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::features::Features;
use crate::map::{Georef, MapPx};
use crate::map_index::Level;
use crate::EngineError;
use wildfix_geo::{LatLon, Metres};

pub mod files;

/// Seed of the far-away sample: the same map always gets the same layer.
const SAMPLE_SEED: u64 = 0x10ca1;

/// How cells are rated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocalizabilityParams {
    /// Side of a cell, metres (rounded to whole pixels of the finest level). 50 m: the
    /// distance at which a fix counts as wrong, small enough to follow a shore or a field's
    /// edge when planning a path; a photo matched at the finest level (60-170 m above
    /// ground) covers 2x2 to 5x4 cells, and a cell holds about 80 keypoints at the index's
    /// default density, enough for the shares below to mean something.
    pub cell_m: f64,
    /// Pyramid level whose keypoints are rated: the finest, where photos below ~170 m are
    /// matched (the easy set and the hard set's low photos, which fail most).
    pub level: usize,
    /// Keypoints at least this far from a cell's centre count as "far away": matched there,
    /// a photo of the cell would be fixed hundreds of metres off.
    pub far_m: f64,
    /// Far-away keypoints compared, a fixed random sample of the level's (bounds the cost on
    /// a large map; repeated patterns have many copies, so a sample finds them).
    pub far_sample: usize,
    /// A cell's strongest keypoints whose distinctiveness is judged (the ones a photo's own
    /// top-scoring keypoints would match).
    pub queries_per_cell: usize,
    /// A keypoint is distinctive when its best far-away similarity stays below this: the
    /// similarity a true photo match reaches (the search matcher accepts 0.75; XFeat's own
    /// matcher asks 0.82, which cross-season matches rarely reach).
    pub max_far_similarity: f32,
    /// Keypoint score at which a cell holding its nominal share of keypoints has full
    /// texture (XFeat's map keypoints: a quarter score below 0.05, half above 0.07).
    pub reference_score: f32,
    /// A cell with less of its area on imagery than this share has no imagery to rate.
    pub min_covered: f32,
    /// Side of the square of cells around a cell whose own ratings are averaged into its
    /// score (rounded to an odd number of cells). 150 m: what a photo 100 m above ground
    /// with an 80 deg lens sees (170 x 125 m). On the full WildNav map's hard set it
    /// predicted the photos that fail better than the cell alone at one seed (AUC 0.73
    /// against 0.63) and as well at another (0.57, 0.56): docs/BENCHMARKS.md.
    pub footprint_m: f64,
    /// Score from which a cell is good ...
    pub good_score: f32,
    /// ... and fair; below it poor.
    pub fair_score: f32,
}

impl Default for LocalizabilityParams {
    fn default() -> Self {
        Self {
            cell_m: 50.0,
            level: 0,
            far_m: 300.0,
            far_sample: 8192,
            queries_per_cell: 64,
            max_far_similarity: 0.8,
            reference_score: 0.05,
            min_covered: 0.25,
            footprint_m: 150.0,
            // On the full WildNav map a quarter of the cells score below 0.4 and half above
            // 0.6 (a textured cell's distinctiveness is typically 0.6-1).
            good_score: 0.6,
            fair_score: 0.4,
        }
    }
}

impl LocalizabilityParams {
    /// Checks the ranges, which also bound the cost: at most `queries_per_cell` x
    /// `far_sample` similarities per cell.
    pub fn validate(&self) -> Result<(), EngineError> {
        let bad = |why: String| Err(EngineError::Invalid(format!("localizability: {why}")));
        if !(5.0..=1000.0).contains(&self.cell_m) {
            return bad(format!("cell of {} m outside 5..1000", self.cell_m));
        }
        if !(self.far_m >= self.cell_m && self.far_m <= 100_000.0) {
            return bad(format!(
                "far-away distance {} m must be at least the cell ({} m) and at most 100 km",
                self.far_m, self.cell_m
            ));
        }
        if !(1..=65_536).contains(&self.far_sample) {
            return bad(format!("far sample {} outside 1..=65536", self.far_sample));
        }
        if !(1..=1024).contains(&self.queries_per_cell) {
            return bad(format!(
                "keypoints judged per cell {} outside 1..=1024",
                self.queries_per_cell
            ));
        }
        if !(-1.0..=1.0).contains(&self.max_far_similarity) {
            return bad(format!(
                "similarity bar {} outside -1..1",
                self.max_far_similarity
            ));
        }
        if !(self.reference_score.is_finite() && self.reference_score > 0.0) {
            return bad(format!(
                "reference score {} must be positive",
                self.reference_score
            ));
        }
        if !(self.min_covered > 0.0 && self.min_covered <= 1.0) {
            return bad(format!(
                "least covered share {} outside (0, 1]",
                self.min_covered
            ));
        }
        if !(self.footprint_m >= self.cell_m && self.footprint_m <= 1000.0) {
            return bad(format!(
                "footprint of {} m must be at least the cell ({} m) and at most 1 km",
                self.footprint_m, self.cell_m
            ));
        }
        if !(0.0 <= self.fair_score && self.fair_score < self.good_score && self.good_score <= 1.0)
        {
            return bad(format!(
                "class bars must be 0 <= fair ({}) < good ({}) <= 1",
                self.fair_score, self.good_score
            ));
        }
        Ok(())
    }
}

/// What a cell is rated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CellClass {
    /// (Almost) no imagery: a hole or outside the map. Nothing to match, nothing rated.
    NoImagery,
    /// Score below `fair_score`: expect no fix, or a doubtful one.
    Poor,
    /// Score from `fair_score` to `good_score`.
    Fair,
    /// Score from `good_score`.
    Good,
}

impl CellClass {
    /// Every class, best first.
    pub const ALL: [CellClass; 4] = [Self::Good, Self::Fair, Self::Poor, Self::NoImagery];

    /// Its name in files and tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::NoImagery => "no imagery",
            Self::Poor => "poor",
            Self::Fair => "fair",
            Self::Good => "good",
        }
    }
}

impl fmt::Display for CellClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One cell's rating.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Share of the cell's area on imagery.
    pub covered: f32,
    /// Keypoints of the rated level in the cell.
    pub keypoints: u32,
    /// The cell's own texture, 0..=1 (see the module documentation).
    pub texture: f32,
    /// The cell's own distinctiveness, 0..=1.
    pub distinctiveness: f32,
    /// The mean texture x distinctiveness of the cells with imagery in the footprint around
    /// this one; 0 without imagery.
    pub score: f32,
    /// The class of the score.
    pub class: CellClass,
}

/// The cells' grid: square cells of whole pixels of the finest level's mosaic, from its
/// north-west corner, rows from the north. Linear in lat/lon like the mosaic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CellGrid {
    georef: Georef,
    cell_px: u32,
    /// Cells west to east.
    pub cols: u32,
    /// Cells north to south.
    pub rows: u32,
}

impl CellGrid {
    /// Cells of about `cell_m` over the mosaic of `georef` (the last column and row reach
    /// past its east and south edges).
    pub fn new(georef: &Georef, cell_m: f64) -> Self {
        let cell_px = (cell_m / georef.gsd().0).round().max(1.0) as u32;
        Self {
            georef: *georef,
            cell_px,
            cols: georef.width.div_ceil(cell_px).max(1),
            rows: georef.height.div_ceil(cell_px).max(1),
        }
    }

    /// Number of cells.
    fn len(&self) -> usize {
        self.cols as usize * self.rows as usize
    }

    /// Side of a cell on the ground.
    pub fn cell_size(&self) -> Metres {
        Metres(f64::from(self.cell_px) * self.georef.gsd().0)
    }

    /// The index (row-major, north row first) of the cell holding `p`, `None` off the grid.
    pub fn index_of(&self, p: LatLon) -> Option<usize> {
        self.index_at(self.georef.to_px(p))
    }

    /// The cell index of a pixel of the finest level.
    fn index_at(&self, px: MapPx) -> Option<usize> {
        let (c, r) = (
            px.x.div_euclid(f64::from(self.cell_px)),
            px.y.div_euclid(f64::from(self.cell_px)),
        );
        (c >= 0.0 && r >= 0.0 && c < f64::from(self.cols) && r < f64::from(self.rows))
            .then(|| r as usize * self.cols as usize + c as usize)
    }

    /// The mean of the `Some` values of `values` (one per cell) within `reach` cells of cell
    /// `i` in each direction (`i` itself must have one).
    fn mean_around(&self, values: &[Option<f32>], i: usize, reach: usize) -> f32 {
        let (cols, rows) = (self.cols as usize, self.rows as usize);
        let (c, r) = (i % cols, i / cols);
        let (mut sum, mut n) = (0.0, 0);
        for rr in r.saturating_sub(reach)..(r + reach + 1).min(rows) {
            for cc in c.saturating_sub(reach)..(c + reach + 1).min(cols) {
                if let Some(v) = values[rr * cols + cc] {
                    sum += v;
                    n += 1;
                }
            }
        }
        sum / n as f32
    }

    /// The centre of cell `i` in pixels of the finest level.
    fn centre(&self, i: usize) -> MapPx {
        let (c, r) = (i % self.cols as usize, i / self.cols as usize);
        let side = f64::from(self.cell_px);
        MapPx {
            x: (c as f64 + 0.5) * side,
            y: (r as f64 + 0.5) * side,
        }
    }

    /// The extent of cells `c0..c1` west to east and `r0..r1` north to south; `None` where it
    /// reaches past valid lat/lon.
    fn extent_of(&self, (c0, c1): (u32, u32), (r0, r1): (u32, u32)) -> Option<Extent> {
        let side = f64::from(self.cell_px);
        let corner = |c: u32, r: u32| {
            self.georef.to_latlon(MapPx {
                x: f64::from(c) * side,
                y: f64::from(r) * side,
            })
        };
        let (nw, se) = (corner(c0, r0)?, corner(c1, r1)?);
        Some(Extent {
            west: nw.lon_deg(),
            south: se.lat_deg(),
            east: se.lon_deg(),
            north: nw.lat_deg(),
        })
    }

    /// The whole grid's extent (the GeoTIFF's), `None` past valid lat/lon.
    pub fn extent(&self) -> Option<Extent> {
        self.extent_of((0, self.cols), (0, self.rows))
    }

    /// Cell `i`'s extent (row-major, north row first).
    pub fn cell_extent(&self, i: usize) -> Option<Extent> {
        let (c, r) = (
            (i % self.cols as usize) as u32,
            (i / self.cols as usize) as u32,
        );
        self.extent_of((c, c + 1), (r, r + 1))
    }
}

/// A north-up box in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extent {
    /// Western longitude.
    pub west: f64,
    /// Southern latitude.
    pub south: f64,
    /// Eastern longitude.
    pub east: f64,
    /// Northern latitude.
    pub north: f64,
}

/// The share of each cell on imagery, from the finest mosaic's coverage mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    grid: CellGrid,
    covered: Vec<f32>,
}

impl Coverage {
    /// Counts the covered pixels of `mask` (a mosaic's coverage: non-zero on imagery, on
    /// the grid of `georef`) per cell of about `cell_m`.
    pub fn of(georef: &Georef, mask: &GrayImage, cell_m: f64) -> Self {
        let grid = CellGrid::new(georef, cell_m);
        let mut counts = vec![0u64; grid.len()];
        let cell = grid.cell_px as usize;
        for (y, row) in mask.rows().enumerate() {
            let base = y / cell * grid.cols as usize;
            for (x, px) in row.enumerate() {
                if px[0] > 0 {
                    counts[base + x / cell] += 1;
                }
            }
        }
        let area = (cell * cell) as f64;
        Self {
            grid,
            covered: counts.iter().map(|&n| (n as f64 / area) as f32).collect(),
        }
    }

    /// The coverage `layer` was rated with, to rate the same cells again.
    pub fn of_layer(layer: &Localizability) -> Self {
        Self {
            grid: layer.grid,
            covered: layer.cells.iter().map(|c| c.covered).collect(),
        }
    }
}

/// The rated grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Localizability {
    /// How it was rated.
    pub params: LocalizabilityParams,
    /// Where the cells are.
    pub grid: CellGrid,
    /// Row-major, the north row first.
    pub cells: Vec<Cell>,
}

impl Localizability {
    /// Rates every cell of `coverage`'s grid from the keypoints of `levels[params.level]`,
    /// extracted at `keypoints_per_mpx`.
    pub fn rate(
        levels: &[Level],
        keypoints_per_mpx: usize,
        coverage: &Coverage,
        params: &LocalizabilityParams,
    ) -> Result<Self, EngineError> {
        params.validate()?;
        let level = levels.get(params.level).ok_or_else(|| {
            EngineError::Invalid(format!(
                "localizability: level {} of a map with {}",
                params.level,
                levels.len()
            ))
        })?;
        let grid = coverage.grid;
        let features = &level.features;
        // Keypoint positions in the grid's pixels, through lat/lon: levels need not share
        // the finest one's pixel grid.
        let at: Vec<Option<MapPx>> = features
            .keypoints
            .iter()
            .map(|&[x, y]| {
                let p = level.georef.to_latlon(MapPx {
                    x: f64::from(x),
                    y: f64::from(y),
                })?;
                Some(grid.georef.to_px(p))
            })
            .collect();
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); grid.len()];
        for (i, px) in at.iter().enumerate() {
            if let Some(c) = px.and_then(|px| grid.index_at(px)) {
                members[c].push(i);
            }
        }
        // The strongest keypoints of each cell are the ones judged.
        for m in &mut members {
            m.sort_by(|&a, &b| features.scores[b].total_cmp(&features.scores[a]));
        }
        let sample = FarSample::new(features, &at, params.far_sample);
        let far_px = params.far_m / grid.georef.gsd().0;
        let rated: Vec<usize> = (0..grid.len())
            .filter(|&c| coverage.covered[c] >= params.min_covered)
            .collect();
        let distinct = distinct_shares(&rated, &members, features, &sample, &grid, far_px, params);

        // A cell's nominal keypoints: its covered area at the level's density.
        let cell_m2 = grid.cell_size().0.powi(2);
        let level_px_m2 = level.gsd().0.powi(2);
        let mut cells: Vec<Cell> = coverage
            .covered
            .iter()
            .zip(&members)
            .map(|(&covered, m)| Cell {
                covered,
                keypoints: m.len() as u32,
                texture: 0.0,
                distinctiveness: 0.0,
                score: 0.0,
                class: CellClass::NoImagery,
            })
            .collect();
        for (&c, d) in rated.iter().zip(distinct) {
            let cell = &mut cells[c];
            let nominal =
                keypoints_per_mpx as f64 * f64::from(cell.covered) * cell_m2 / level_px_m2 / 1e6;
            // A fold from +0: an empty sum of floats is -0, which files would show.
            let mass = members[c]
                .iter()
                .fold(0.0, |m, &i| m + f64::from(features.scores[i]));
            cell.texture = (mass / (f64::from(params.reference_score) * nominal)).min(1.0) as f32;
            cell.distinctiveness = d;
        }
        let own: Vec<Option<f32>> = cells
            .iter()
            .map(|c| (c.covered >= params.min_covered).then_some(c.texture * c.distinctiveness))
            .collect();
        let reach = ((params.footprint_m / grid.cell_size().0 - 1.0) / 2.0)
            .round()
            .max(0.0) as usize;
        for &c in &rated {
            let cell = &mut cells[c];
            cell.score = grid.mean_around(&own, c, reach);
            cell.class = if cell.score >= params.good_score {
                CellClass::Good
            } else if cell.score >= params.fair_score {
                CellClass::Fair
            } else {
                CellClass::Poor
            };
        }
        Ok(Self {
            params: params.clone(),
            grid,
            cells,
        })
    }

    /// The cell holding `p`, `None` off the grid.
    pub fn at(&self, p: LatLon) -> Option<&Cell> {
        self.grid.index_of(p).map(|i| &self.cells[i])
    }

    /// The class of the cell holding `p` (no imagery off the grid).
    pub fn class_at(&self, p: LatLon) -> CellClass {
        self.at(p).map_or(CellClass::NoImagery, |c| c.class)
    }

    /// Cells of class `class`.
    pub fn count(&self, class: CellClass) -> usize {
        self.cells.iter().filter(|c| c.class == class).count()
    }
}

impl fmt::Display for Localizability {
    /// One line: the cells and how many of each class.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let counts: Vec<String> = CellClass::ALL
            .iter()
            .map(|&c| format!("{} {c}", self.count(c)))
            .collect();
        write!(
            f,
            "{} x {} cells of {:.1} m: {}",
            self.grid.cols,
            self.grid.rows,
            self.grid.cell_size().0,
            counts.join(", ")
        )
    }
}

/// The keypoints far-away ones are drawn from: their descriptors as one matrix, their
/// positions in the grid's pixels.
struct FarSample {
    descriptors: Array2<f32>,
    at: Vec<MapPx>,
}

impl FarSample {
    /// At most `count` of `features`' keypoints (those with a position), chosen at random
    /// with a fixed seed.
    fn new(features: &Features, at: &[Option<MapPx>], count: usize) -> Self {
        let placed: Vec<usize> = (0..features.len()).filter(|&i| at[i].is_some()).collect();
        let mut rng = SmallRng::seed_from_u64(SAMPLE_SEED);
        let mut chosen: Vec<usize> =
            rand::seq::index::sample(&mut rng, placed.len(), count.min(placed.len()))
                .into_iter()
                .map(|k| placed[k])
                .collect();
        chosen.sort_unstable();
        let d = features.dim;
        let mut flat = Vec::with_capacity(chosen.len() * d);
        for &i in &chosen {
            flat.extend_from_slice(features.descriptor(i));
        }
        Self {
            descriptors: Array2::from_shape_vec((chosen.len(), d), flat)
                .expect("rows of the descriptor length"),
            at: chosen.iter().map(|&i| at[i].expect("placed")).collect(),
        }
    }
}

/// The distinctive share of each cell in `cells`, in order, the cells split among scoped
/// threads.
fn distinct_shares(
    cells: &[usize],
    members: &[Vec<usize>],
    features: &Features,
    sample: &FarSample,
    grid: &CellGrid,
    far_px: f64,
    params: &LocalizabilityParams,
) -> Vec<f32> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(cells.len())
        .max(1);
    let chunk = cells.len().div_ceil(threads).max(1);
    std::thread::scope(|s| {
        let handles: Vec<_> = cells
            .chunks(chunk)
            .map(|part| {
                s.spawn(move || {
                    let mut sims = Array2::<f32>::zeros((params.queries_per_cell, sample.at.len()));
                    part.iter()
                        .map(|&c| {
                            let queries =
                                &members[c][..members[c].len().min(params.queries_per_cell)];
                            let far: Vec<bool> = {
                                let centre = grid.centre(c);
                                sample
                                    .at
                                    .iter()
                                    .map(|p| (p.x - centre.x).hypot(p.y - centre.y) >= far_px)
                                    .collect()
                            };
                            distinct_share(
                                queries,
                                features,
                                sample,
                                &far,
                                params.max_far_similarity,
                                &mut sims,
                            )
                        })
                        .collect::<Vec<f32>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a localizability thread panicked"))
            .collect()
    })
}

/// The share of `queries` whose best similarity among the sample's `far` keypoints is below
/// `max_similarity` (1 with nothing far away: no place to be confused with; 0 with no
/// keypoints). `sims` holds one block of similarities, rows for at least `queries`.
fn distinct_share(
    queries: &[usize],
    features: &Features,
    sample: &FarSample,
    far: &[bool],
    max_similarity: f32,
    sims: &mut Array2<f32>,
) -> f32 {
    if queries.is_empty() {
        return 0.0;
    }
    if !far.contains(&true) {
        return 1.0;
    }
    let d = features.dim;
    let mut flat = Vec::with_capacity(queries.len() * d);
    for &i in queries {
        flat.extend_from_slice(features.descriptor(i));
    }
    let q =
        ArrayView2::from_shape((queries.len(), d), &flat).expect("rows of the descriptor length");
    let mut block = sims.slice_mut(ndarray::s![..queries.len(), ..]);
    ndarray::linalg::general_mat_mul(1.0, &q, &sample.descriptors.t(), 0.0, &mut block);
    let distinct = block
        .rows()
        .into_iter()
        .filter(|row| {
            row.iter()
                .zip(far)
                .all(|(&s, &is_far)| !is_far || s < max_similarity)
        })
        .count();
    distinct as f32 / queries.len() as f32
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;

    /// A 1 x 1 km map at 1 m/px (992 x 999 px): cells of 50 m are 50 px, 20 x 20 of them.
    fn georef() -> Georef {
        Georef::spanning(
            LatLon::new(60.0089, 22.0).unwrap(),
            LatLon::new(60.0, 22.0179).unwrap(),
            Metres(1.0),
        )
    }

    const DIM: usize = 64;

    fn unit(rng: &mut SmallRng) -> Vec<f32> {
        let d: Vec<f32> = (0..DIM).map(|_| rng.random::<f32>() - 0.5).collect();
        let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        d.iter().map(|x| x / norm).collect()
    }

    /// `n` keypoints of score `score` spread over cell (`col`, `row`), with these descriptors.
    fn fill(f: &mut Features, (col, row): (u32, u32), score: f32, descriptors: &[Vec<f32>]) {
        for (k, d) in descriptors.iter().enumerate() {
            let (dx, dy) = ((k % 5) as f32 * 9.0 + 4.0, (k / 5) as f32 * 9.0 + 4.0);
            f.keypoints
                .push([col as f32 * 50.0 + dx, row as f32 * 50.0 + dy]);
            f.scores.push(score);
            f.descriptors.extend_from_slice(d);
        }
    }

    /// The cells within one cell of (`col`, `row`): a photo's footprint (150 m) around it.
    fn block((col, row): (u32, u32)) -> impl Iterator<Item = (u32, u32)> {
        (row - 1..=row + 1).flat_map(move |r| (col - 1..=col + 1).map(move |c| (c, r)))
    }

    /// Textured cells of random descriptors around (2, 2) and alone at (17, 3); a repeated
    /// pattern around (2, 10) whose descriptors recur 650 m east around (15, 10); a hole
    /// over cells (10..=11, 15..=16); everything else imagery without keypoints.
    fn layer() -> Localizability {
        let georef = georef();
        let mut rng = SmallRng::seed_from_u64(5);
        let mut f = Features::empty(DIM);
        for cell in block((2, 2)).chain([(17, 3)]) {
            let distinct: Vec<Vec<f32>> = (0..20).map(|_| unit(&mut rng)).collect();
            fill(&mut f, cell, 0.2, &distinct);
        }
        for (here, there) in block((2, 10)).zip(block((15, 10))) {
            let pattern: Vec<Vec<f32>> = (0..20).map(|_| unit(&mut rng)).collect();
            fill(&mut f, here, 0.2, &pattern);
            let again: Vec<Vec<f32>> = pattern
                .iter()
                .map(|d| {
                    let d: Vec<f32> = d
                        .iter()
                        .map(|x| x + 0.01 * (rng.random::<f32>() - 0.5))
                        .collect();
                    let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
                    d.iter().map(|x| x / norm).collect()
                })
                .collect();
            fill(&mut f, there, 0.2, &again);
        }
        let mut mask = GrayImage::from_pixel(georef.width, georef.height, image::Luma([255]));
        for y in 750..850 {
            for x in 500..600 {
                mask.put_pixel(x, y, image::Luma([0]));
            }
        }
        let levels = [Level {
            georef,
            features: f,
            turns: Vec::new(),
        }];
        let params = LocalizabilityParams::default();
        let coverage = Coverage::of(&georef, &mask, params.cell_m);
        Localizability::rate(&levels, 4000, &coverage, &params).unwrap()
    }

    fn cell(layer: &Localizability, col: usize, row: usize) -> Cell {
        layer.cells[row * layer.grid.cols as usize + col]
    }

    #[test]
    fn grid_is_aligned_with_the_finest_mosaic() {
        let layer = layer();
        assert_eq!((layer.grid.cols, layer.grid.rows), (20, 20));
        assert_eq!(layer.grid.cell_size(), Metres(50.0));
        let e = layer.grid.extent().unwrap();
        assert!((e.north - 60.0089).abs() < 1e-12 && (e.west - 22.0).abs() < 1e-12);
        // A position finds its cell, and the cell's extent holds it.
        let p = LatLon::new(60.0085, 22.0025).unwrap();
        let i = layer.grid.index_of(p).unwrap();
        let c = layer.grid.cell_extent(i).unwrap();
        assert!(
            (c.south..c.north).contains(&p.lat_deg()) && (c.west..c.east).contains(&p.lon_deg())
        );
        assert_eq!(layer.at(p), Some(&layer.cells[i]));
        assert_eq!(
            layer.class_at(LatLon::new(61.0, 22.0).unwrap()),
            CellClass::NoImagery
        );
    }

    #[test]
    fn distinctive_texture_is_good() {
        let c = cell(&layer(), 2, 2);
        assert_eq!(c.keypoints, 20);
        assert_eq!((c.texture, c.distinctiveness, c.score), (1.0, 1.0, 1.0));
        assert_eq!(c.class, CellClass::Good, "{c:?}");
    }

    #[test]
    fn a_photo_sees_its_footprint_not_its_cell() {
        let layer = layer();
        // Alone in a textureless field: a photo above it sees mostly the field.
        let alone = cell(&layer, 17, 3);
        assert_eq!((alone.texture, alone.distinctiveness), (1.0, 1.0));
        assert!((alone.score - 1.0 / 9.0).abs() < 1e-6, "{alone:?}");
        assert_eq!(alone.class, CellClass::Poor);
        // Beside the textured block, a third of the footprint is textured.
        let beside = cell(&layer, 4, 2);
        assert!((beside.score - 1.0 / 3.0).abs() < 1e-6, "{beside:?}");
    }

    #[test]
    fn textureless_imagery_is_poor() {
        let c = cell(&layer(), 7, 3);
        assert_eq!((c.covered, c.keypoints, c.score), (1.0, 0, 0.0));
        assert_eq!(c.class, CellClass::Poor);
    }

    #[test]
    fn a_pattern_repeated_far_away_is_not_distinctive() {
        let layer = layer();
        for (col, row) in [(2, 10), (15, 10)] {
            let c = cell(&layer, col, row);
            assert_eq!(c.texture, 1.0, "textured, {c:?}");
            assert_eq!(c.distinctiveness, 0.0, "but found again 650 m away, {c:?}");
            assert_eq!(c.class, CellClass::Poor);
        }
    }

    #[test]
    fn holes_have_no_imagery_and_are_not_poor() {
        let layer = layer();
        for (col, row) in [(10, 15), (11, 16)] {
            let c = cell(&layer, col, row);
            assert_eq!((c.covered, c.class), (0.0, CellClass::NoImagery));
        }
        assert_eq!(layer.count(CellClass::NoImagery), 4);
        let total: usize = CellClass::ALL.iter().map(|&c| layer.count(c)).sum();
        assert_eq!(total, 400);
        // The block's centre and its four edge neighbours (6 of 9 textured cells around them).
        assert_eq!(layer.count(CellClass::Good), 5);
        assert!(
            layer
                .to_string()
                .starts_with("20 x 20 cells of 50.0 m: 5 good, "),
            "{layer}"
        );
    }

    #[test]
    fn bounded_cost_parameters_are_checked() {
        let ok = LocalizabilityParams::default();
        assert!(ok.validate().is_ok());
        for bad in [
            LocalizabilityParams {
                cell_m: 1.0,
                ..ok.clone()
            },
            LocalizabilityParams {
                far_m: 10.0,
                ..ok.clone()
            },
            LocalizabilityParams {
                far_sample: 0,
                ..ok.clone()
            },
            LocalizabilityParams {
                far_sample: 1 << 20,
                ..ok.clone()
            },
            LocalizabilityParams {
                queries_per_cell: 0,
                ..ok.clone()
            },
            LocalizabilityParams {
                queries_per_cell: 5000,
                ..ok.clone()
            },
            LocalizabilityParams {
                reference_score: 0.0,
                ..ok.clone()
            },
            LocalizabilityParams {
                min_covered: 0.0,
                ..ok.clone()
            },
            LocalizabilityParams {
                fair_score: 0.7,
                ..ok.clone()
            },
            LocalizabilityParams {
                footprint_m: 20.0,
                ..ok.clone()
            },
        ] {
            let err = bad.validate().unwrap_err().to_string();
            assert!(err.contains("localizability"), "{err}");
        }
        let levels = [Level {
            georef: georef(),
            features: Features::empty(DIM),
            turns: Vec::new(),
        }];
        let mask = GrayImage::new(10, 10);
        let coverage = Coverage::of(&georef(), &mask, ok.cell_m);
        let beyond = LocalizabilityParams { level: 1, ..ok };
        assert!(Localizability::rate(&levels, 4000, &coverage, &beyond).is_err());
    }

    #[test]
    fn geojson_is_lon_lat_with_counter_clockwise_rings() {
        let layer = layer();
        let v: serde_json::Value =
            serde_json::from_str(&files::low_confidence_geojson(&layer).unwrap()).unwrap();
        assert_eq!(v["type"], "FeatureCollection");
        let features = v["features"].as_array().unwrap();
        assert_eq!(features.len(), layer.count(CellClass::Poor));
        for f in features {
            assert_eq!(f["properties"]["class"], "poor");
            let ring = f["geometry"]["coordinates"][0].as_array().unwrap();
            let pts: Vec<(f64, f64)> = ring
                .iter()
                .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
                .collect();
            assert_eq!(pts.first(), pts.last(), "closed");
            for &(lon, lat) in &pts {
                assert!((22.0..=22.0181).contains(&lon) && (59.999..=60.009).contains(&lat));
            }
            // Shoelace: positive area is counter-clockwise with x = lon east, y = lat north.
            let area: f64 = pts
                .windows(2)
                .map(|w| w[0].0 * w[1].1 - w[1].0 * w[0].1)
                .sum();
            assert!(area > 0.0, "{ring:?}");
        }
    }

    #[test]
    fn geotiff_holds_the_scores_and_the_georeference() {
        let layer = layer();
        let bytes = files::geotiff(&layer).unwrap();
        let mut d = tiff::decoder::Decoder::new(std::io::Cursor::new(bytes)).unwrap();
        assert_eq!(d.dimensions().unwrap(), (20, 20));
        let tiff::decoder::DecodingResult::F32(values) = d.read_image().unwrap() else {
            panic!("not Float32");
        };
        let expected: Vec<f32> = layer
            .cells
            .iter()
            .map(|c| {
                if c.class == CellClass::NoImagery {
                    files::NODATA
                } else {
                    c.score
                }
            })
            .collect();
        assert_eq!(values, expected);
        use tiff::tags::Tag;
        let e = layer.grid.extent().unwrap();
        let scale = d.get_tag_f64_vec(Tag::ModelPixelScaleTag).unwrap();
        assert!((scale[0] * 20.0 - (e.east - e.west)).abs() < 1e-12);
        assert!((scale[1] * 20.0 - (e.north - e.south)).abs() < 1e-12);
        let tie = d.get_tag_f64_vec(Tag::ModelTiepointTag).unwrap();
        assert_eq!(tie, vec![0.0, 0.0, 0.0, e.west, e.north, 0.0]);
        let keys = d.get_tag_u16_vec(Tag::GeoKeyDirectoryTag).unwrap();
        assert_eq!(&keys[12..], &[2048, 0, 1, 4326]);
        assert_eq!(d.get_tag_ascii_string(Tag::GdalNodata).unwrap(), "-1");
    }
}
