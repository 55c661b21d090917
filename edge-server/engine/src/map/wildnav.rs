//! WildNav's `map.csv`: north-up tiles, position inside a tile linear in latitude and
//! longitude between its corners (the thesis' eq. 3.1/3.2).

use std::path::{Path, PathBuf};

use image::{imageops, GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

use super::Georef;
use crate::EngineError;
use wildfix_dataset::{listed_path, PathPolicy};
use wildfix_geo::{Area, LatLon, Metres};

/// One tile of `map.csv`: an image file and the lat/lon of its top-left and bottom-right corners.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tile {
    /// Image file name as written in `map.csv` (relative to the csv's folder).
    pub file: String,
    /// North-west corner.
    pub top_left: LatLon,
    /// South-east corner.
    pub bottom_right: LatLon,
}

impl Tile {
    /// True when `p` lies inside the tile.
    pub fn contains(&self, p: LatLon) -> bool {
        Area {
            north_west: self.top_left,
            south_east: self.bottom_right,
        }
        .contains(p)
    }
}

/// WildNav's map: its tiles and the folder they live in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TileSet {
    /// Folder holding the tile images.
    pub dir: PathBuf,
    /// Tiles in `map.csv` order.
    pub tiles: Vec<Tile>,
}

impl TileSet {
    /// Reads WildNav's `map.csv` (`Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long`),
    /// tolerating the spaces and quotes of the original file.
    pub fn from_csv(path: &Path) -> Result<Self, EngineError> {
        let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(text.as_bytes());
        let bad = |line: usize, why: String| {
            EngineError::Map(format!("{}:{line}: {why}", path.display()))
        };
        let mut tiles = Vec::new();
        for (i, record) in reader.records().enumerate() {
            let line = i + 2;
            let record = record.map_err(|e| bad(line, e.to_string()))?;
            if record.iter().all(str::is_empty) {
                continue;
            }
            if record.len() < 5 {
                return Err(bad(
                    line,
                    format!("expected 5 columns, found {}", record.len()),
                ));
            }
            let num = |c: usize| -> Result<f64, EngineError> {
                let field = record[c].trim_matches(|ch| ch == '"' || ch == '\'' || ch == ' ');
                field
                    .parse::<f64>()
                    .map_err(|_| bad(line, format!("column {} is not a number: {field:?}", c + 1)))
            };
            let corner = |lat, lon| LatLon::new(lat, lon).map_err(|e| bad(line, e.to_string()));
            let top_left = corner(num(1)?, num(2)?)?;
            let bottom_right = corner(num(3)?, num(4)?)?;
            if top_left.lat_deg() <= bottom_right.lat_deg()
                || top_left.lon_deg() >= bottom_right.lon_deg()
            {
                return Err(bad(
                    line,
                    "top-left corner must be north-west of bottom-right".into(),
                ));
            }
            let file = record[0]
                .trim_matches(|ch| ch == '"' || ch == '\'')
                .to_string();
            listed_path(&dir, &file, PathPolicy::Confined).map_err(|why| bad(line, why))?;
            tiles.push(Tile {
                file,
                top_left,
                bottom_right,
            });
        }
        if tiles.is_empty() {
            return Err(EngineError::Map(format!(
                "{}: no tiles listed",
                path.display()
            )));
        }
        Ok(Self { dir, tiles })
    }

    /// Path of a tile's image.
    pub fn tile_path(&self, tile: &Tile) -> PathBuf {
        self.dir.join(&tile.file)
    }

    /// Ground resolution of the finest tile, metres per pixel, from its image's header and
    /// its corners (the mean of its east-west and north-south pixel sizes).
    pub fn native_gsd(&self) -> Result<Metres, EngineError> {
        self.tiles
            .iter()
            .try_fold(Metres(f64::INFINITY), |finest, tile| {
                let path = self.tile_path(tile);
                let (w, h) = image::image_dimensions(&path).map_err(|e| EngineError::Image {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                let corner = LatLon::new(tile.top_left.lat_deg(), tile.bottom_right.lon_deg())
                    .expect("valid by construction");
                let across = tile.top_left.haversine(corner).0 / f64::from(w.max(1));
                let down = corner.haversine(tile.bottom_right).0 / f64::from(h.max(1));
                Ok(Metres(finest.0.min((across + down) / 2.0)))
            })
    }

    /// True when `p` lies on imagery (inside some tile, not in a hole or outside the map).
    pub fn covers(&self, p: LatLon) -> bool {
        self.tiles.iter().any(|t| t.contains(p))
    }

    /// The bounding box of all tiles: `(north-west, south-east)` corners.
    pub fn bounds(&self) -> (LatLon, LatLon) {
        let lat = |t: &Tile| (t.bottom_right.lat_deg(), t.top_left.lat_deg());
        let lon = |t: &Tile| (t.top_left.lon_deg(), t.bottom_right.lon_deg());
        let (south, north) = self
            .tiles
            .iter()
            .map(lat)
            .fold((f64::MAX, f64::MIN), |(s, n), (a, b)| (s.min(a), n.max(b)));
        let (west, east) = self
            .tiles
            .iter()
            .map(lon)
            .fold((f64::MAX, f64::MIN), |(w, e), (a, b)| (w.min(a), e.max(b)));
        // Tile corners are valid positions, so their extremes are too.
        (
            LatLon::new(north, west).expect("valid by construction"),
            LatLon::new(south, east).expect("valid by construction"),
        )
    }

    /// Pastes every tile into the mosaic at its corners (each resized to the grid).
    pub(crate) fn paint(
        &self,
        georef: &Georef,
        image: &mut RgbImage,
        coverage: &mut GrayImage,
    ) -> Result<(), EngineError> {
        for tile in &self.tiles {
            let path = self.tile_path(tile);
            let img = image::open(&path)
                .map_err(|e| EngineError::Image {
                    path: path.clone(),
                    reason: e.to_string(),
                })?
                .to_rgb8();
            let a = georef.to_px(tile.top_left);
            let b = georef.to_px(tile.bottom_right);
            let (x0, y0) = (a.x.round() as i64, a.y.round() as i64);
            let w = (b.x.round() as i64 - x0).max(1) as u32;
            let h = (b.y.round() as i64 - y0).max(1) as u32;
            let resized = imageops::resize(&img, w, h, imageops::FilterType::Triangle);
            imageops::replace(image, &resized, x0, y0);
            imageops::replace(
                coverage,
                &GrayImage::from_pixel(w, h, image::Luma([255])),
                x0,
                y0,
            );
        }
        Ok(())
    }
}
