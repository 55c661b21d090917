//! Map features, extracted once for the whole mosaic and kept in a versioned cache file.
//!
//! WildNav recomputed every tile's features for every photo; here `build-map` runs the
//! extractor over the mosaic once, and each photo only queries the keypoints of its region.
//!
//! Cache layout: `MAGIC`, format version (u32 LE), SHA-256 of the body, then the postcard body.
//! A cache of another format version, with a bad checksum, built with other model weights or
//! for tiles that changed since, is rejected with a message that says to rebuild it.

use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::features::{Extractor, Features};
use crate::map::{Georef, Map, MapPx, Mosaic};
use crate::EngineError;
use wildfix_geo::{LatLon, Metres};

const MAGIC: &[u8; 8] = b"WFIXMAP\0";
/// Version of the cache layout; bump on any change to [`MapIndex`]'s serialised form.
pub const FORMAT_VERSION: u32 = 1;

/// Side of the square windows the mosaic is cut into for extraction (the extractor sees
/// images of bounded size), and their overlap, so no keypoint loses its context at a seam.
const WINDOW: u32 = 1024;
const OVERLAP: u32 = 64;
/// Keypoints closer than this to uncovered pixels sit on the artificial edge of a hole.
const HOLE_MARGIN_PX: f64 = 10.0;

/// Extraction settings stored with the cache.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IndexParams {
    /// Ground sampling distance of the mosaic features are extracted from, m/px.
    pub gsd: Metres,
    /// Keypoints per million mosaic pixels.
    pub keypoints_per_mpx: usize,
}

impl Default for IndexParams {
    fn default() -> Self {
        Self {
            gsd: Metres(0.35),
            keypoints_per_mpx: 4000,
        }
    }
}

/// Map keypoints in mosaic pixel coordinates, with the georeference to turn them into lat/lon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapIndex {
    /// The map the index was built from.
    pub map: Map,
    /// Mosaic grid of the keypoints.
    pub georef: Georef,
    /// Settings used.
    pub params: IndexParams,
    /// Extractor name.
    pub extractor: String,
    /// Extractor model identity (SHA-256 of its weights).
    pub model_id: String,
    /// Byte length of each tile file at build time, to detect changed tiles.
    pub tile_sizes: Vec<u64>,
    /// All keypoints of the map.
    pub features: Features,
}

impl MapIndex {
    /// Extracts features over the whole mosaic. `progress(done, total)` is called per window.
    pub fn build(
        map: &Map,
        mosaic: &Mosaic,
        extractor: &dyn Extractor,
        params: IndexParams,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<Self, EngineError> {
        let gray = mosaic.gray();
        let (w, h) = gray.dimensions();
        let step = WINDOW - OVERLAP;
        let starts = |len: u32| {
            (0..len.saturating_sub(OVERLAP).max(1))
                .step_by(step as usize)
                .collect::<Vec<_>>()
        };
        let windows: Vec<(u32, u32)> = starts(h)
            .into_iter()
            .flat_map(|y| starts(w).into_iter().map(move |x| (x, y)))
            .collect();
        let mut features = Features::empty(0);
        for (i, &(x0, y0)) in windows.iter().enumerate() {
            let (ww, wh) = (WINDOW.min(w - x0), WINDOW.min(h - y0));
            let crop = image::imageops::crop_imm(&gray, x0, y0, ww, wh).to_image();
            let k = (params.keypoints_per_mpx as u64 * u64::from(ww) * u64::from(wh) / 1_000_000)
                .max(64);
            let f = extractor.extract(&crop, k as usize)?;
            if features.dim == 0 {
                features = Features::empty(f.dim);
            }
            // Each window owns the keypoints of its core; overlaps only provide context.
            let half = f64::from(OVERLAP) / 2.0;
            let (lo_x, lo_y) = (
                if x0 == 0 { 0.0 } else { half },
                if y0 == 0 { 0.0 } else { half },
            );
            let hi_x = if x0 + ww >= w {
                f64::from(ww)
            } else {
                f64::from(ww) - half
            };
            let hi_y = if y0 + wh >= h {
                f64::from(wh)
            } else {
                f64::from(wh) - half
            };
            for j in 0..f.len() {
                let [kx, ky] = f.keypoints[j];
                let (kx, ky) = (f64::from(kx), f64::from(ky));
                let px = MapPx {
                    x: kx + f64::from(x0),
                    y: ky + f64::from(y0),
                };
                if kx >= lo_x
                    && kx < hi_x
                    && ky >= lo_y
                    && ky < hi_y
                    && mosaic.covered_around(px, HOLE_MARGIN_PX)
                {
                    features.keypoints.push([px.x as f32, px.y as f32]);
                    features.scores.push(f.scores[j]);
                    features.descriptors.extend_from_slice(f.descriptor(j));
                }
            }
            progress(i + 1, windows.len());
        }
        Ok(Self {
            map: map.clone(),
            georef: mosaic.georef,
            params,
            extractor: extractor.name().to_string(),
            model_id: extractor.model_id().to_string(),
            tile_sizes: tile_sizes(map),
            features,
        })
    }

    /// Indices of keypoints within `radius` of `centre`.
    pub fn within(&self, centre: LatLon, radius: Metres) -> Vec<u32> {
        let c = self.georef.to_px(centre);
        let r = radius.0 / self.georef.gsd().0;
        let r2 = (r * r) as f32;
        let (cx, cy) = (c.x as f32, c.y as f32);
        (0..self.features.len() as u32)
            .filter(|&i| {
                let [x, y] = self.features.keypoints[i as usize];
                (x - cx).powi(2) + (y - cy).powi(2) <= r2
            })
            .collect()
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
        // Tiles beside the cache that changed since the build make it stale.
        let now = tile_sizes(&index.map);
        let changed = index
            .map
            .tiles
            .iter()
            .zip(now.iter().zip(&index.tile_sizes))
            .find(|(_, (n, b))| **n != 0 && n != b);
        if let Some((tile, _)) = changed {
            return Err(cache_err(
                path,
                format!(
                    "stale: tile {} changed since the cache was built; rebuild it",
                    tile.file
                ),
            ));
        }
        Ok(index)
    }
}

/// Size of each tile file, 0 where the file is absent (a cache may travel without its tiles).
fn tile_sizes(map: &Map) -> Vec<u64> {
    map.tiles
        .iter()
        .map(|t| {
            std::fs::metadata(map.tile_path(t))
                .map(|m| m.len())
                .unwrap_or(0)
        })
        .collect()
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
    use crate::map::Tile;

    fn sample_index() -> MapIndex {
        let tile = Tile {
            file: "does-not-exist.png".into(),
            top_left: LatLon::new(60.001, 22.0).unwrap(),
            bottom_right: LatLon::new(60.0, 22.002).unwrap(),
        };
        let map = Map {
            dir: std::env::temp_dir(),
            tiles: vec![tile],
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
        MapIndex {
            map,
            georef,
            params: IndexParams::default(),
            extractor: "xfeat".into(),
            model_id: "abc".into(),
            tile_sizes: vec![0],
            features,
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
    fn region_query() {
        let index = sample_index();
        let centre = index.georef.to_latlon(MapPx { x: 100.0, y: 50.0 }).unwrap();
        assert_eq!(index.within(centre, Metres(5.0)), vec![1]);
        assert_eq!(index.within(centre, Metres(60.0)).len(), 2);
        assert_eq!(index.within(centre, Metres(80.0)).len(), 3);
    }
}
