//! Map features, extracted once for the whole mosaic and kept in a versioned cache file.
//!
//! WildNav recomputed every tile's features for every photo; here `build-map` runs the
//! extractor over the mosaic once, and each photo only queries the keypoints of its region.
//! The map is kept as a pyramid: features at several ground resolutions ([`Level`]), so a
//! photo from 50 m and one from 1000 m are both matched at about their own resolution
//! ([`choose_level`]) instead of being up- or downscaled by an order of magnitude.
//!
//! Cache layout: `MAGIC`, format version (u32 LE), SHA-256 of the body, then the postcard body.
//! A cache of another format version, with a bad checksum, built with other model weights or
//! for source files that changed since (size, then SHA-256), is rejected with a message that
//! says to rebuild it. The sources' CRS, zoom and area are part of the stored [`Map`].

use std::path::{Path, PathBuf};

use image::GrayImage;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::features::{Extractor, Features};
use crate::localizability::{Coverage, Localizability, LocalizabilityParams};
use crate::map::{Georef, Map, MapPx, Mosaic};
use crate::retrieval::{Retrieval, RetrievalParams};
use crate::EngineError;
use wildfix_geo::Metres;

const MAGIC: &[u8; 8] = b"WFIXMAP\0";
/// Version of the cache layout; bump on any change to [`MapIndex`]'s serialised form.
/// 3: map sources of every kind with file stamps, and the localizability layer
/// ([`MapIndex::localizability`]). 4: the retrieval index ([`MapIndex::retrieval`]). 5: its
/// inverted file of landmarks. 6: the small levels' turned copies ([`Level::turns`]).
pub const FORMAT_VERSION: u32 = 6;

/// Heading errors, degrees, that a small level's turned copies stand in for ([`Level::turns`]):
/// the compass offsets the search would otherwise try one extraction each.
pub const TURNS_DEG: [f64; 6] = [15.0, -15.0, 30.0, -30.0, 45.0, -45.0];
/// Levels with at most this many keypoints carry turned copies: such a level is matched
/// whole or nearly (the WildNav map's 1.4 and 2.8 m/px levels, ~1 000 and ~200), so seven
/// times its keypoints is still a cheap match, where seven extractions of a photo that may
/// be larger than the whole level are not.
const TURNED_MAX_KEYPOINTS: usize = 2000;
/// ... and whose mosaic is at most this large: a wide map with little imagery can have few
/// keypoints at a level yet a mosaic whose turned canvases (up to twice its pixels) would
/// take gigabytes and minutes to extract.
const TURNED_MAX_PIXELS: u64 = 16_000_000;

/// Side of the square windows the mosaic is cut into for extraction (the extractor sees
/// images of bounded size), and their overlap, so no keypoint loses its context at a seam.
const WINDOW: u32 = 1024;
const OVERLAP: u32 = 64;
/// Keypoints closer than this to uncovered pixels sit on the artificial edge of a hole.
const HOLE_MARGIN_PX: f64 = 10.0;

/// Most pyramid levels a map may have.
pub const MAX_LEVELS: usize = 8;

/// Extraction settings stored with the cache.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexParams {
    /// Ground sampling distance of each pyramid level, finest first, m/px. Empty when asking
    /// for an index: chosen from the imagery's resolution ([`levels_for`]) as it is built;
    /// a built index's own params always list them.
    pub levels: Vec<Metres>,
    /// Keypoints per million mosaic pixels (at every level).
    pub keypoints_per_mpx: usize,
    /// The retrieval index's settings.
    pub retrieval: RetrievalParams,
}

impl Default for IndexParams {
    fn default() -> Self {
        Self {
            levels: Vec::new(),
            keypoints_per_mpx: 4000,
            retrieval: RetrievalParams::default(),
        }
    }
}

/// The finest rung of the default pyramid's ladder, m/px: a 640-px-wide 80 deg camera at
/// 60-100 m AGL. Each rung doubles the altitude served.
const LADDER_FINEST: Metres = Metres(0.175);
/// The default pyramid's coarsest level, m/px: photos from ~1.5 km AGL.
const LADDER_COARSEST: Metres = Metres(2.8);

/// The default pyramid for imagery of `imagery` m/px: the rungs 0.175 x 2^k m/px from the
/// first at or above the imagery's resolution (a finer level would hold only interpolated
/// pixels) to 2.8 m/px, or that first rung alone when the imagery is coarser still. For the
/// WildNav tiles (0.135 m/px) 0.175 to 2.8; for 0.27-0.35 m/px imagery 0.35 to 2.8.
pub fn levels_for(imagery: Metres) -> Vec<Metres> {
    let rung = |k: i32| Metres(LADDER_FINEST.0 * 2f64.powi(k));
    // Rounding must not push imagery at a rung's own resolution onto the next one; NaN
    // starts at the finest rung, infinity at an infinite one (which `validate` refuses).
    let first = ((imagery.0 / LADDER_FINEST.0).log2() - 1e-6)
        .ceil()
        .clamp(0.0, 60.0) as i32;
    let mut levels = vec![rung(first)];
    levels.extend(
        (first + 1..)
            .map(rung)
            .take_while(|g| g.0 <= LADDER_COARSEST.0 * (1.0 + 1e-6)),
    );
    levels
}

impl IndexParams {
    /// These params with the levels chosen from `map`'s imagery when none are given,
    /// checked.
    pub fn for_map(mut self, map: &Map) -> Result<Self, EngineError> {
        if self.levels.is_empty() {
            let imagery = map.native_gsd()?;
            if !(imagery.0.is_finite() && imagery.0 > 0.0) {
                return Err(EngineError::Map(format!(
                    "the imagery's resolution came out as {} m/px; give the levels (--levels)",
                    imagery.0
                )));
            }
            let mut levels = levels_for(imagery);
            // A map too large to paint at its finest rungs starts where it fits: a 100 km²
            // area of 0.135 m/px imagery at 0.7 m/px. The coarsest rung is kept either way,
            // and `mosaic` names the size if even that is too large.
            let fits = levels
                .iter()
                .position(|&g| map.mosaic_fits(g))
                .unwrap_or(levels.len() - 1);
            if fits > 0 {
                tracing::warn!(
                    finest = levels[fits].0,
                    skipped = ?levels[..fits].iter().map(|g| g.0).collect::<Vec<_>>(),
                    "the map is too large to index at its finer levels"
                );
            }
            self.levels = levels.split_off(fits);
        }
        self.validate()?;
        Ok(self)
    }

    /// Checks the levels: none (chosen from the imagery) or 1..=[`MAX_LEVELS`] of them,
    /// finest first, each 0.02..=100 m/px and at least 1.2x coarser than the one before.
    pub fn validate(&self) -> Result<(), EngineError> {
        let bad = |why: String| Err(EngineError::Invalid(format!("map levels: {why}")));
        if self.levels.len() > MAX_LEVELS {
            return bad(format!(
                "1 to {MAX_LEVELS} levels, got {}",
                self.levels.len()
            ));
        }
        for (i, g) in self.levels.iter().enumerate() {
            if !(0.02..=100.0).contains(&g.0) {
                return bad(format!("{} m/px outside 0.02..100", g.0));
            }
            if i > 0 && g.0 < 1.2 * self.levels[i - 1].0 {
                return bad(format!(
                    "{} m/px after {} m/px: list them finest first, each at least 1.2x coarser",
                    g.0,
                    self.levels[i - 1].0
                ));
            }
        }
        if !(16..=100_000).contains(&self.keypoints_per_mpx) {
            return bad(format!(
                "keypoints per MP must be in 16..=100000, got {}",
                self.keypoints_per_mpx
            ));
        }
        Ok(())
    }
}

/// The level to match a photo of ground sampling distance `photo_gsd` at: the one nearest to
/// it in ratio (so the photo is resized least), then the next coarser ones in turn until
/// `fits` accepts one (the normalised photo must stay within the size matched). `None` when
/// even the coarsest does not fit.
pub fn choose_level(
    levels: &[Metres],
    photo_gsd: Metres,
    fits: impl Fn(usize) -> bool,
) -> Option<usize> {
    let misfit = |g: &Metres| (g.0 / photo_gsd.0).ln().abs();
    let nearest =
        (0..levels.len()).min_by(|&a, &b| misfit(&levels[a]).total_cmp(&misfit(&levels[b])))?;
    (nearest..levels.len()).find(|&i| fits(i))
}

/// One ground resolution of the map: its mosaic grid and the keypoints extracted there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Level {
    /// Mosaic grid of the keypoints.
    pub georef: Georef,
    /// Keypoints in this level's mosaic pixels.
    pub features: Features,
    /// The same map as a photo normalised at a heading off by [`TURNS_DEG`] shows it: its
    /// mosaic turned by each, extracted, the keypoints placed back in this level's pixels.
    /// Matched together with [`Level::features`], they resolve a compass error in one match
    /// (XFeat's descriptors are not rotation invariant). Empty on large levels.
    pub turns: Vec<Turn>,
}

/// One turned copy of a level's keypoints (see [`Level::turns`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Turn {
    /// Heading error it stands in for, degrees (clockwise).
    pub degrees: f64,
    /// Keypoints in the level's (unturned) mosaic pixels, descriptors of the turned mosaic.
    pub features: Features,
}

impl Level {
    /// Metres per pixel.
    pub fn gsd(&self) -> Metres {
        self.georef.gsd()
    }

    /// The keypoints within `radius_px` of `centre`, in order.
    pub fn within(&self, centre: MapPx, radius_px: f64) -> Features {
        let inside = in_circle(centre, radius_px);
        self.features.filter(|_, p| inside(p))
    }
}

/// Whether a keypoint (a level's pixels) lies within `radius_px` of `centre`: the one test
/// every region of a level selects its keypoints by.
pub fn in_circle(centre: MapPx, radius_px: f64) -> impl Fn([f32; 2]) -> bool {
    let r2 = (radius_px * radius_px) as f32;
    let (cx, cy) = (centre.x as f32, centre.y as f32);
    move |[x, y]| (x - cx).powi(2) + (y - cy).powi(2) <= r2
}

/// Map keypoints of every pyramid level, with the georeference of each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapIndex {
    /// The map the index was built from.
    pub map: Map,
    /// Settings used.
    pub params: IndexParams,
    /// Extractor name.
    pub extractor: String,
    /// Extractor model identity (SHA-256 of its weights).
    pub model_id: String,
    /// Each source file at build time, to detect changed sources.
    pub files: Vec<FileStamp>,
    /// The pyramid, finest first (as `params.levels`).
    pub levels: Vec<Level>,
    /// How well a photo can be fixed at each place, rated from `levels`.
    pub localizability: Localizability,
    /// Which windows of each level a photo without a prior is matched against; `None` for
    /// a map with fewer keypoints than the codebook has words (it is matched whole).
    pub retrieval: Option<Retrieval>,
}

impl MapIndex {
    /// Extracts features over the whole mosaic at every level of `params`.
    /// `progress(done, total)` is called per extraction window.
    pub fn build(
        map: &Map,
        extractor: &dyn Extractor,
        params: IndexParams,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<Self, EngineError> {
        let params = params.for_map(map)?;
        let grids: Vec<Georef> = params.levels.iter().map(|&g| map.georef(g)).collect();
        let total: usize = grids.iter().map(|g| windows(g.width, g.height).len()).sum();
        let mut done = 0;
        let mut levels = Vec::with_capacity(grids.len());
        let rating = LocalizabilityParams::default();
        let mut coverage = None;
        for &gsd in &params.levels {
            let mosaic = map.mosaic(gsd, |_| {})?;
            // The finest mosaic says which cells of the localizability layer have imagery.
            coverage.get_or_insert_with(|| {
                Coverage::of(&mosaic.georef, &mosaic.coverage, rating.cell_m)
            });
            let gray = mosaic.gray();
            let features =
                extract_level(&mosaic, &gray, extractor, params.keypoints_per_mpx, || {
                    done += 1;
                    progress(done, total);
                })?;
            let pixels = u64::from(gray.width()) * u64::from(gray.height());
            let turns = if features.len() <= TURNED_MAX_KEYPOINTS && pixels <= TURNED_MAX_PIXELS {
                TURNS_DEG
                    .iter()
                    .map(|&degrees| {
                        Ok(Turn {
                            degrees,
                            features: extract_turned(
                                &mosaic,
                                &gray,
                                degrees,
                                extractor,
                                params.keypoints_per_mpx,
                            )?,
                        })
                    })
                    .collect::<Result<_, EngineError>>()?
            } else {
                Vec::new()
            };
            levels.push(Level {
                georef: mosaic.georef,
                features,
                turns,
            });
        }
        let coverage = coverage.expect("validated: at least one level");
        let t = std::time::Instant::now();
        let localizability =
            Localizability::rate(&levels, params.keypoints_per_mpx, &coverage, &rating)?;
        tracing::info!(ms = t.elapsed().as_millis() as u64, %localizability, "localizability rated");
        let t = std::time::Instant::now();
        let retrieval = Retrieval::build(&levels, params.retrieval.clone());
        tracing::info!(
            ms = t.elapsed().as_millis() as u64,
            windows = retrieval.as_ref().map_or(0, |r| r
                .levels
                .iter()
                .map(|c| c.windows())
                .sum::<usize>()),
            "retrieval index built"
        );
        Ok(Self {
            map: map.clone(),
            params,
            extractor: extractor.name().to_string(),
            model_id: extractor.model_id().to_string(),
            files: map
                .files()
                .iter()
                .map(|p| FileStamp::of(p))
                .collect::<Result<_, _>>()?,
            levels,
            localizability,
            retrieval,
        })
    }

    /// The keypoints of level `level` within `radius_px` of `centre`, through the
    /// retrieval index's blocks when there is one (a cost independent of the map's size).
    pub fn within(&self, level: usize, centre: MapPx, radius_px: f64) -> Features {
        let l = &self.levels[level];
        match self.retrieval.as_ref().and_then(|r| r.levels.get(level)) {
            Some(cells) => cells.within(&l.features, centre, radius_px),
            None => l.within(centre, radius_px),
        }
    }

    /// Keypoints over all levels.
    pub fn keypoints(&self) -> usize {
        self.levels.iter().map(|l| l.features.len()).sum()
    }

    /// The finest level, whose grid reports positions most precisely.
    pub fn finest(&self) -> &Level {
        &self.levels[0]
    }

    /// Writes the cache file.
    pub fn save(&self, path: &Path) -> Result<(), EngineError> {
        let body =
            postcard::to_allocvec(self).map_err(|e| cache_err(path, format!("encode: {e}")))?;
        let mut out = Vec::with_capacity(body.len() + 44);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&Sha256::digest(&body));
        out.extend_from_slice(&body);
        std::fs::write(path, out).map_err(|e| EngineError::io(path, e))
    }

    /// Reads a cache file and checks it against the extractor that will query it.
    /// `expected_model_id` is the SHA-256 of the extractor's weights.
    pub fn load(path: &Path, expected_model_id: &str) -> Result<Self, EngineError> {
        let bytes = std::fs::read(path).map_err(|e| EngineError::io(path, e))?;
        if bytes.len() < 44 || &bytes[..8] != MAGIC {
            return Err(cache_err(path, "not a wildfix map cache".into()));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if version != FORMAT_VERSION {
            return Err(cache_err(
                path,
                format!("format version {version}, this build reads {FORMAT_VERSION}; rebuild it with `edge-server build-map`"),
            ));
        }
        let body = &bytes[44..];
        if Sha256::digest(body).as_slice() != &bytes[12..44] {
            return Err(cache_err(
                path,
                "checksum mismatch: the file is corrupt; rebuild it with `edge-server build-map`"
                    .into(),
            ));
        }
        let index: MapIndex =
            postcard::from_bytes(body).map_err(|e| cache_err(path, format!("decode: {e}")))?;
        if index.model_id != expected_model_id {
            return Err(cache_err(
                path,
                format!(
                    "built with {} weights {}, but the loaded model is {expected_model_id}; rebuild it with `edge-server build-map`",
                    index.extractor, index.model_id
                ),
            ));
        }
        if index.levels.is_empty() || index.levels.len() != index.params.levels.len() {
            return Err(cache_err(
                path,
                "no pyramid levels: the file is corrupt; rebuild it with `edge-server build-map`"
                    .into(),
            ));
        }
        if index
            .retrieval
            .as_ref()
            .is_some_and(|r| !r.fits(&index.levels))
        {
            return Err(cache_err(
                path,
                "the retrieval index does not match the keypoints: the file is corrupt; rebuild it with `edge-server build-map`"
                    .into(),
            ));
        }
        // Sources beside the cache that changed since the build make it stale.
        if let Some(why) = index.files.iter().find_map(FileStamp::changed) {
            return Err(cache_err(
                path,
                format!("stale: {why} since the cache was built; rebuild it"),
            ));
        }
        Ok(index)
    }
}

/// Window origins covering a `w` x `h` mosaic.
fn windows(w: u32, h: u32) -> Vec<(u32, u32)> {
    let step = WINDOW - OVERLAP;
    let starts = |len: u32| {
        (0..len.saturating_sub(OVERLAP).max(1))
            .step_by(step as usize)
            .collect::<Vec<_>>()
    };
    starts(h)
        .into_iter()
        .flat_map(|y| starts(w).into_iter().map(move |x| (x, y)))
        .collect()
}

/// The features of one mosaic (`gray`: its imagery in grayscale), window by window
/// (`window_done` after each).
fn extract_level(
    mosaic: &Mosaic,
    gray: &GrayImage,
    extractor: &dyn Extractor,
    keypoints_per_mpx: usize,
    window_done: impl FnMut(),
) -> Result<Features, EngineError> {
    let place = |px: MapPx| mosaic.covered_around(px, HOLE_MARGIN_PX).then_some(px);
    extract_canvas(gray, extractor, keypoints_per_mpx, place, window_done)
}

/// The features of `mosaic` (`gray`: its imagery in grayscale) turned about its centre so
/// that every bearing from there is `degrees` less (what a photo normalised at a heading
/// that many degrees short of its true one sees), placed back in the mosaic's pixels.
fn extract_turned(
    mosaic: &Mosaic,
    gray: &GrayImage,
    degrees: f64,
    extractor: &dyn Extractor,
    keypoints_per_mpx: usize,
) -> Result<Features, EngineError> {
    let (w, h) = (f64::from(gray.width()), f64::from(gray.height()));
    let (sin, cos) = degrees.to_radians().sin_cos();
    let size = (
        (w * cos.abs() + h * sin.abs()).ceil(),
        (w * sin.abs() + h * cos.abs()).ceil(),
    );
    // Turned point = R (point - mosaic centre) + canvas centre, R = [[cos, sin], [-sin, cos]]
    // in pixels (y down): a bearing b from the centre becomes b - degrees.
    let (mx, my, kx, ky) = (w / 2.0, h / 2.0, size.0 / 2.0, size.1 / 2.0);
    let to_mosaic = nalgebra::Matrix3::new(
        cos,
        -sin,
        mx - cos * kx + sin * ky,
        sin,
        cos,
        my - sin * kx - cos * ky,
        0.0,
        0.0,
        1.0,
    );
    let canvas = crate::photo::warp_image(gray, &to_mosaic, (size.0 as u32, size.1 as u32));
    // Keypoints sit on pixel centres at integers; the warp's continuous frame has them at +0.5.
    let place = |px: MapPx| {
        let p = to_mosaic * nalgebra::Vector3::new(px.x + 0.5, px.y + 0.5, 1.0);
        let back = MapPx {
            x: p.x - 0.5,
            y: p.y - 0.5,
        };
        mosaic.covered_around(back, HOLE_MARGIN_PX).then_some(back)
    };
    extract_canvas(&canvas, extractor, keypoints_per_mpx, place, || {})
}

/// The features of `gray`, window by window (`window_done` after each), each keypoint put
/// where `place` says (dropped where it says `None`: on or near no imagery).
fn extract_canvas(
    gray: &GrayImage,
    extractor: &dyn Extractor,
    keypoints_per_mpx: usize,
    place: impl Fn(MapPx) -> Option<MapPx>,
    mut window_done: impl FnMut(),
) -> Result<Features, EngineError> {
    let (w, h) = gray.dimensions();
    let mut features = Features::empty(0);
    for (x0, y0) in windows(w, h) {
        let (ww, wh) = (WINDOW.min(w - x0), WINDOW.min(h - y0));
        let crop = image::imageops::crop_imm(gray, x0, y0, ww, wh).to_image();
        let k = (keypoints_per_mpx as u64 * u64::from(ww) * u64::from(wh) / 1_000_000).max(64);
        let f = extractor.extract(&crop, k as usize)?;
        if features.dim == 0 {
            features = Features::empty(f.dim);
        }
        // Each window owns the keypoints of its core; overlaps only provide context.
        let half = f64::from(OVERLAP) / 2.0;
        let lo_x = if x0 == 0 { 0.0 } else { half };
        let lo_y = if y0 == 0 { 0.0 } else { half };
        let hi_x = f64::from(ww) - if x0 + ww >= w { 0.0 } else { half };
        let hi_y = f64::from(wh) - if y0 + wh >= h { 0.0 } else { half };
        for j in 0..f.len() {
            let [kx, ky] = f.keypoints[j];
            let (kx, ky) = (f64::from(kx), f64::from(ky));
            let px = MapPx {
                x: kx + f64::from(x0),
                y: ky + f64::from(y0),
            };
            if !((lo_x..hi_x).contains(&kx) && (lo_y..hi_y).contains(&ky)) {
                continue;
            }
            if let Some(px) = place(px) {
                features.keypoints.push([px.x as f32, px.y as f32]);
                features.scores.push(f.scores[j]);
                features.descriptors.extend_from_slice(f.descriptor(j));
            }
        }
        window_done();
    }
    Ok(features)
}

/// A source file as it was when the cache was built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileStamp {
    /// The file.
    pub path: PathBuf,
    /// Its length, bytes.
    pub len: u64,
    /// Its modification time (seconds, nanoseconds since the Unix epoch), when known.
    pub modified: Option<(u64, u32)>,
    /// SHA-256 of its content.
    pub sha256: [u8; 32],
}

impl FileStamp {
    /// Reads and hashes `path`.
    pub fn of(path: &Path) -> Result<Self, EngineError> {
        let meta = std::fs::metadata(path).map_err(|e| EngineError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            len: meta.len(),
            modified: modified(&meta),
            sha256: sha256_file(path)?,
        })
    }

    /// Why the file no longer is what it was; `None` when unchanged or absent (a cache may
    /// travel without its sources). The content is hashed only when the size is the same and
    /// the modification time is not (a copy), so loading stays cheap.
    pub fn changed(&self) -> Option<String> {
        let meta = std::fs::metadata(&self.path).ok()?;
        let name = self.path.display();
        if meta.len() != self.len {
            return Some(format!("{name} changed size"));
        }
        if modified(&meta) == self.modified {
            return None;
        }
        match sha256_file(&self.path) {
            Ok(sum) if sum == self.sha256 => None,
            Ok(_) => Some(format!("{name} changed")),
            Err(e) => Some(format!("{name} is unreadable ({e})")),
        }
    }
}

fn modified(meta: &std::fs::Metadata) -> Option<(u64, u32)> {
    let t = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?;
    Some((t.as_secs(), t.subsec_nanos()))
}

fn sha256_file(path: &Path) -> Result<[u8; 32], EngineError> {
    let mut file = std::fs::File::open(path).map_err(|e| EngineError::io(path, e))?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|e| EngineError::io(path, e))?;
    Ok(hasher.finalize().into())
}

fn cache_err(path: &Path, reason: String) -> EngineError {
    EngineError::Cache {
        path: path.to_path_buf(),
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Source, Tile, TileSet};
    use wildfix_geo::LatLon;

    fn sample_index() -> MapIndex {
        let tile = Tile {
            file: "does-not-exist.png".into(),
            top_left: LatLon::new(60.001, 22.0).unwrap(),
            bottom_right: LatLon::new(60.0, 22.002).unwrap(),
        };
        let map = Map {
            sources: vec![Source::Tiles(TileSet {
                dir: std::env::temp_dir(),
                tiles: vec![tile],
            })],
        };
        let georef = map.georef(Metres(0.5));
        let mut features = Features::empty(2);
        for (i, p) in [[10.0, 10.0], [100.0, 50.0], [200.0, 150.0]]
            .into_iter()
            .enumerate()
        {
            features.keypoints.push(p);
            features.scores.push(i as f32);
            features.descriptors.extend_from_slice(&[1.0, 0.0]);
        }
        let levels = vec![Level {
            georef,
            features,
            turns: Vec::new(),
        }];
        let mask = image::GrayImage::from_pixel(georef.width, georef.height, image::Luma([255]));
        let rating = LocalizabilityParams::default();
        let coverage = Coverage::of(&georef, &mask, rating.cell_m);
        MapIndex {
            map,
            params: IndexParams {
                levels: vec![Metres(0.5)],
                ..IndexParams::default()
            },
            extractor: "xfeat".into(),
            model_id: "abc".into(),
            files: Vec::new(),
            localizability: Localizability::rate(&levels, 4000, &coverage, &rating).unwrap(),
            retrieval: None,
            levels,
        }
    }

    #[test]
    fn cache_round_trip_and_rejections() {
        let dir = std::env::temp_dir().join(format!("wildfix-cache-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("map.wfx");
        let index = sample_index();
        index.save(&path).unwrap();
        assert_eq!(MapIndex::load(&path, "abc").unwrap(), index);

        let err = MapIndex::load(&path, "other").unwrap_err().to_string();
        assert!(err.contains("rebuild"), "{err}");

        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        assert!(MapIndex::load(&path, "abc")
            .unwrap_err()
            .to_string()
            .contains("corrupt"));

        bytes[8] = 99;
        std::fs::write(&path, &bytes).unwrap();
        assert!(MapIndex::load(&path, "abc")
            .unwrap_err()
            .to_string()
            .contains("format version 99"));

        std::fs::write(&path, b"hello").unwrap();
        assert!(MapIndex::load(&path, "abc")
            .unwrap_err()
            .to_string()
            .contains("not a wildfix map cache"));
    }

    #[test]
    fn a_changed_source_makes_the_cache_stale_a_copy_or_an_absent_one_does_not() {
        let dir = std::env::temp_dir().join(format!("wildfix-stamp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (source, cache) = (dir.join("ortho.tif"), dir.join("map.wfx"));
        std::fs::write(&source, b"imagery v1").unwrap();
        let mut index = sample_index();
        index.files = vec![FileStamp::of(&source).unwrap()];
        index.save(&cache).unwrap();
        assert!(MapIndex::load(&cache, "abc").is_ok());
        // Same bytes written again (a copy: new modification time): still fresh.
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&source, b"imagery v1").unwrap();
        assert!(MapIndex::load(&cache, "abc").is_ok());
        // Same size, other content.
        std::fs::write(&source, b"imagery v2").unwrap();
        let err = MapIndex::load(&cache, "abc").unwrap_err().to_string();
        assert!(
            err.contains("stale") && err.contains("ortho.tif changed"),
            "{err}"
        );
        std::fs::write(&source, b"imagery, longer").unwrap();
        let err = MapIndex::load(&cache, "abc").unwrap_err().to_string();
        assert!(err.contains("changed size"), "{err}");
        std::fs::remove_file(&source).unwrap();
        assert!(MapIndex::load(&cache, "abc").is_ok());
    }

    #[test]
    fn region_query() {
        let level = &sample_index().levels[0];
        let centre = MapPx { x: 100.0, y: 50.0 };
        assert_eq!(level.within(centre, 10.0).keypoints, vec![[100.0, 50.0]]);
        assert_eq!(level.within(centre, 120.0).len(), 2);
        assert_eq!(level.within(centre, 160.0).len(), 3);
    }

    #[test]
    fn level_nearest_in_ratio_then_coarser_until_it_fits() {
        let levels = [Metres(0.35), Metres(0.7), Metres(1.4)];
        let any = |_| true;
        // Finer than every level, between levels (nearest in ratio), coarser than all.
        assert_eq!(choose_level(&levels, Metres(0.1), any), Some(0));
        assert_eq!(choose_level(&levels, Metres(0.48), any), Some(0));
        assert_eq!(choose_level(&levels, Metres(0.5), any), Some(1));
        assert_eq!(choose_level(&levels, Metres(2.6), any), Some(2));
        // A photo too large for its level goes coarser, never finer.
        assert_eq!(choose_level(&levels, Metres(0.35), |i| i >= 1), Some(1));
        assert_eq!(choose_level(&levels, Metres(0.7), |i| i == 0), None);
        assert_eq!(choose_level(&[], Metres(0.7), any), None);
    }

    #[test]
    fn default_levels_start_at_the_imagerys_resolution() {
        let gsds = |imagery| {
            levels_for(Metres(imagery))
                .iter()
                .map(|g| g.0)
                .collect::<Vec<_>>()
        };
        // WildNav's tiles, the sample's half-resolution ones, a rung exactly, 30 cm imagery.
        assert_eq!(gsds(0.135), [0.175, 0.35, 0.7, 1.4, 2.8]);
        assert_eq!(gsds(0.27), [0.35, 0.7, 1.4, 2.8]);
        assert_eq!(gsds(0.35), [0.35, 0.7, 1.4, 2.8]);
        assert_eq!(gsds(0.3), [0.35, 0.7, 1.4, 2.8]);
        // Finer than the ladder: it starts at its finest; coarser than its top: one level.
        assert_eq!(gsds(0.05), [0.175, 0.35, 0.7, 1.4, 2.8]);
        assert_eq!(gsds(4.0), [5.6]);
        // Nonsense resolutions end, and what they give is refused.
        assert_eq!(gsds(f64::NAN), [0.175, 0.35, 0.7, 1.4, 2.8]);
        let absurd = IndexParams {
            levels: levels_for(Metres(f64::INFINITY)),
            ..IndexParams::default()
        };
        assert!(absurd.validate().is_err());
        for imagery in [0.01, 0.135, 1.0, 2.8, 30.0] {
            let params = IndexParams {
                levels: levels_for(Metres(imagery)),
                ..IndexParams::default()
            };
            assert!(params.validate().is_ok(), "{imagery}");
        }
    }

    #[test]
    fn a_map_too_large_for_its_finer_levels_is_indexed_from_the_first_that_fits() {
        // Two 100x100 px tiles of 0.15 m/px imagery 4 km apart: a 16 km² map, 520 MP at
        // 0.175 m/px, 130 MP at 0.35.
        let dir = std::env::temp_dir().join(format!("wfx-large-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        image::RgbImage::new(100, 100)
            .save(dir.join("a.png"))
            .unwrap();
        let tile = |lat: f64, lon: f64| Tile {
            file: "a.png".into(),
            top_left: LatLon::new(lat, lon).unwrap(),
            bottom_right: LatLon::new(lat - 15.0 / 111_320.0, lon + 15.0 / 55_800.0).unwrap(),
        };
        let map = |tiles| Map {
            sources: vec![Source::Tiles(TileSet {
                dir: dir.clone(),
                tiles,
            })],
        };
        let gsds = |map: &Map| {
            let params = IndexParams::default().for_map(map).unwrap();
            params.levels.iter().map(|g| g.0).collect::<Vec<_>>()
        };
        let near = map(vec![tile(60.0, 22.0)]);
        assert_eq!(gsds(&near), [0.175, 0.35, 0.7, 1.4, 2.8]);
        let far = map(vec![tile(60.0, 22.0), tile(59.964, 22.072)]);
        assert!(!far.mosaic_fits(Metres(0.175)) && far.mosaic_fits(Metres(0.35)));
        assert_eq!(gsds(&far), [0.35, 0.7, 1.4, 2.8]);
        // Levels asked for are kept as asked; painting the mosaic names its size.
        let asked = IndexParams {
            levels: vec![Metres(0.175)],
            ..IndexParams::default()
        };
        assert_eq!(asked.clone().for_map(&far).unwrap(), asked);
        let err = far.mosaic(Metres(0.175), |_| {}).unwrap_err().to_string();
        assert!(err.contains("400 MP"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn level_lists_are_checked() {
        let with = |levels: &[f64]| IndexParams {
            levels: levels.iter().map(|&g| Metres(g)).collect(),
            ..IndexParams::default()
        };
        assert!(IndexParams::default().validate().is_ok());
        assert!(with(&[0.5]).validate().is_ok());
        let nine = [0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4, 12.8, 25.6];
        for bad in [&nine[..], &[0.7, 0.35], &[0.35, 0.36], &[0.0], &[f64::NAN]] {
            let err = with(bad).validate().unwrap_err().to_string();
            assert!(err.contains("map levels"), "{err}");
        }
    }
}
