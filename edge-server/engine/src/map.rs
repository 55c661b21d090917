//! The georeferenced map: WildNav's `map.csv`, its tiles, and the mosaic they form.
//!
//! Tiles are north-up and position inside a tile is linear in latitude and longitude between
//! its corners (the thesis' eq. 3.1/3.2). The mosaic keeps that property: its pixel grid is
//! linear in longitude (x) and latitude (y) over the whole map, so one [`Georef`] converts
//! between mosaic pixels and lat/lon everywhere, and a photo straddling tiles is just a photo
//! over one image. Holes between tiles stay holes: [`Map::covers`] says where imagery exists.

use std::path::{Path, PathBuf};

use image::{imageops, GrayImage, Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use crate::EngineError;
use wildfix_dataset::{listed_path, PathPolicy};
use wildfix_geo::{LatLon, Metres};

/// A position in mosaic pixels (x right/east, y down/south) at the mosaic's ground sampling distance.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MapPx {
    /// Column, pixels from the mosaic's west edge.
    pub x: f64,
    /// Row, pixels from the mosaic's north edge.
    pub y: f64,
}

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
        (self.bottom_right.lat_deg()..=self.top_left.lat_deg()).contains(&p.lat_deg())
            && (self.top_left.lon_deg()..=self.bottom_right.lon_deg()).contains(&p.lon_deg())
    }
}

/// A map: its tiles and the folder they live in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Map {
    /// Folder holding the tile images.
    pub dir: PathBuf,
    /// Tiles in `map.csv` order.
    pub tiles: Vec<Tile>,
}

impl Map {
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

    /// The mosaic grid at `gsd` metres per pixel spanning all tiles.
    pub fn georef(&self, gsd: Metres) -> Georef {
        let (nw, se) = self.bounds();
        let (north, west, south, east) = (nw.lat_deg(), nw.lon_deg(), se.lat_deg(), se.lon_deg());
        // Pixel scale is fixed at the map's central latitude; over a few km the metric scale
        // varies by far less than a pixel.
        let centre =
            LatLon::new((north + south) / 2.0, (west + east) / 2.0).expect("valid by construction");
        let (m_lat, m_lon) = centre.metres_per_degree();
        let px_per_deg_lat = m_lat / gsd.0;
        let px_per_deg_lon = m_lon / gsd.0;
        Georef {
            north,
            west,
            px_per_deg_lat,
            px_per_deg_lon,
            gsd,
            width: ((east - west) * px_per_deg_lon).ceil() as u32,
            height: ((north - south) * px_per_deg_lat).ceil() as u32,
        }
    }

    /// Loads every tile and pastes it into one RGB mosaic at `gsd` metres per pixel.
    /// Uncovered pixels stay black and are reported by [`Mosaic::covered`].
    pub fn mosaic(
        &self,
        gsd: Metres,
        mut progress: impl FnMut(usize),
    ) -> Result<Mosaic, EngineError> {
        if !(gsd.0.is_finite() && gsd.0 > 0.01) {
            return Err(EngineError::Invalid(format!(
                "mosaic resolution must be > 0.01 m/px, got {}",
                gsd.0
            )));
        }
        let georef = self.georef(gsd);
        if u64::from(georef.width) * u64::from(georef.height) > 400_000_000 {
            return Err(EngineError::Map(format!(
                "mosaic of {}x{} px at {} m/px is too large; use a coarser resolution",
                georef.width, georef.height, gsd.0
            )));
        }
        let mut image = RgbImage::new(georef.width, georef.height);
        let mut coverage = GrayImage::new(georef.width, georef.height);
        for (i, tile) in self.tiles.iter().enumerate() {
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
            imageops::replace(&mut image, &resized, x0, y0);
            imageops::replace(
                &mut coverage,
                &GrayImage::from_pixel(w, h, image::Luma([255])),
                x0,
                y0,
            );
            progress(i + 1);
        }
        Ok(Mosaic {
            georef,
            image,
            coverage,
        })
    }
}

/// Conversion between mosaic pixels and lat/lon: linear in both axes, north-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Georef {
    north: f64,
    west: f64,
    px_per_deg_lat: f64,
    px_per_deg_lon: f64,
    gsd: Metres,
    /// Mosaic width in pixels.
    pub width: u32,
    /// Mosaic height in pixels.
    pub height: u32,
}

impl Georef {
    /// Ground sampling distance: metres per mosaic pixel.
    pub fn gsd(&self) -> Metres {
        self.gsd
    }

    /// The mosaic pixel of a position (may lie outside the mosaic).
    pub fn to_px(&self, p: LatLon) -> MapPx {
        MapPx {
            x: (p.lon_deg() - self.west) * self.px_per_deg_lon,
            y: (self.north - p.lat_deg()) * self.px_per_deg_lat,
        }
    }

    /// The position of a mosaic pixel; `None` when it is not a valid lat/lon (far outside).
    pub fn to_latlon(&self, px: MapPx) -> Option<LatLon> {
        LatLon::new(
            self.north - px.y / self.px_per_deg_lat,
            self.west + px.x / self.px_per_deg_lon,
        )
        .ok()
    }
}

/// The map as one image at a chosen resolution, with a mask of where imagery exists.
#[derive(Debug)]
pub struct Mosaic {
    /// Pixel <-> lat/lon conversion of this mosaic.
    pub georef: Georef,
    /// RGB imagery; black where uncovered.
    pub image: RgbImage,
    /// 255 where a tile covers the pixel, 0 in holes.
    pub coverage: GrayImage,
}

impl Mosaic {
    /// True when the pixel (rounded) is inside the mosaic and covered by a tile.
    pub fn covered(&self, px: MapPx) -> bool {
        let (x, y) = (px.x.floor(), px.y.floor());
        x >= 0.0
            && y >= 0.0
            && (x as u32) < self.coverage.width()
            && (y as u32) < self.coverage.height()
            && self.coverage.get_pixel(x as u32, y as u32)[0] > 0
    }

    /// True when every pixel within `margin` pixels (a square) of `px` is covered.
    pub fn covered_around(&self, px: MapPx, margin: f64) -> bool {
        [
            (-1.0, -1.0),
            (1.0, -1.0),
            (-1.0, 1.0),
            (1.0, 1.0),
            (0.0, 0.0),
        ]
        .iter()
        .all(|(dx, dy)| {
            self.covered(MapPx {
                x: px.x + dx * margin,
                y: px.y + dy * margin,
            })
        })
    }

    /// The imagery as 8-bit grayscale (uncovered pixels stay 0).
    pub fn gray(&self) -> GrayImage {
        imageops::grayscale(&self.image)
    }

    /// Bilinear colour sample at a sub-pixel position; `None` outside coverage.
    pub fn sample(&self, px: MapPx) -> Option<Rgb<u8>> {
        if !self.covered(px) {
            return None;
        }
        let (w, h) = (self.image.width() as i64, self.image.height() as i64);
        let x = (px.x - 0.5).max(0.0);
        let y = (px.y - 0.5).max(0.0);
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: i64, yy: i64| {
            self.image
                .get_pixel(xx.clamp(0, w - 1) as u32, yy.clamp(0, h - 1) as u32)
        };
        let mut out = [0u8; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let v = (1.0 - fx) * (1.0 - fy) * f64::from(at(x0, y0)[c])
                + fx * (1.0 - fy) * f64::from(at(x0 + 1, y0)[c])
                + (1.0 - fx) * fy * f64::from(at(x0, y0 + 1)[c])
                + fx * fy * f64::from(at(x0 + 1, y0 + 1)[c]);
            *o = v.round().clamp(0.0, 255.0) as u8;
        }
        Some(Rgb(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wildfix-map-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn parses_wildnav_csv_with_spaces_and_quotes() {
        let d = tmpdir("csv");
        let p = write(
            &d,
            "map.csv",
            "Filename, Top_left_lat,Top_left_lon, Bottom_right_lat,Bottom_right_long\n\
             \"sat_map_00.png\", 60.403962 ,22.460441,60.402409, \"22.464059\"\n\n\
             sat_map_01.png,60.403963,22.464054,60.402409,22.467672\n",
        );
        let map = Map::from_csv(&p).unwrap();
        assert_eq!(map.tiles.len(), 2);
        assert_eq!(map.tiles[0].file, "sat_map_00.png");
        assert!((map.tiles[0].bottom_right.lon_deg() - 22.464059).abs() < 1e-12);
        assert_eq!(map.dir, d);
    }

    #[test]
    fn rejects_malformed_rows() {
        let d = tmpdir("bad");
        for (name, body) in [
            ("a.csv", "h\nx.png,60.4,22.4,60.3\n"),
            ("b.csv", "h\nx.png,60.4,abc,60.3,22.5\n"),
            ("c.csv", "h\nx.png,60.3,22.4,60.4,22.5\n"),
            ("d.csv", "h\nx.png,95,22.4,60.4,22.5\n"),
            ("e.csv", "Filename,a,b,c,d\n"),
            ("f.csv", "h\n../x.png,60.4,22.4,60.3,22.5\n"),
            ("g.csv", "h\n/etc/x.png,60.4,22.4,60.3,22.5\n"),
        ] {
            let err = Map::from_csv(&write(&d, name, body)).unwrap_err();
            assert!(matches!(err, EngineError::Map(_)), "{name}: {err}");
        }
    }

    #[test]
    fn georef_round_trip_and_tile_corners() {
        let tile = Tile {
            file: "t.png".into(),
            top_left: LatLon::new(60.403962, 22.460441).unwrap(),
            bottom_right: LatLon::new(60.402409, 22.464059).unwrap(),
        };
        let map = Map {
            dir: PathBuf::new(),
            tiles: vec![tile.clone()],
        };
        let g = map.georef(Metres(0.5));
        let tl = g.to_px(tile.top_left);
        assert!(tl.x.abs() < 1e-9 && tl.y.abs() < 1e-9);
        // The tile is 198.8 m x 172.7 m: at 0.5 m/px that is 397.6 x 345.4 px.
        let br = g.to_px(tile.bottom_right);
        assert!(
            (br.x - 397.4).abs() < 0.5 && (br.y - 345.4).abs() < 0.5,
            "{br:?}"
        );
        let p = LatLon::new(60.4031, 22.4621).unwrap();
        let back = g.to_latlon(g.to_px(p)).unwrap();
        assert!(p.haversine(back).0 < 1e-6);
        // Distance in pixels times the GSD is the distance in metres.
        let q = LatLon::new(60.4028, 22.4635).unwrap();
        let (a, b) = (g.to_px(p), g.to_px(q));
        let px_dist = (a.x - b.x).hypot(a.y - b.y) * 0.5;
        assert!((px_dist - p.haversine(q).0).abs() < 0.05);
        assert!(map.covers(p));
        assert!(!map.covers(LatLon::new(60.41, 22.46).unwrap()));
    }

    #[test]
    fn mosaic_pastes_tiles_and_marks_holes() {
        let d = tmpdir("mosaic");
        // Two tiles side by side with a gap column of the same width to the east.
        RgbImage::from_pixel(40, 30, Rgb([200, 10, 10]))
            .save(d.join("a.png"))
            .unwrap();
        RgbImage::from_pixel(40, 30, Rgb([10, 200, 10]))
            .save(d.join("b.png"))
            .unwrap();
        let p = write(
            &d,
            "map.csv",
            "h\na.png,60.0010,22.0000,60.0000,22.0010\nb.png,60.0010,22.0020,60.0000,22.0030\n",
        );
        let map = Map::from_csv(&p).unwrap();
        let mosaic = map.mosaic(Metres(2.0), |_| {}).unwrap();
        let g = mosaic.georef;
        let in_a = g.to_px(LatLon::new(60.0005, 22.0005).unwrap());
        let hole = g.to_px(LatLon::new(60.0005, 22.0015).unwrap());
        let in_b = g.to_px(LatLon::new(60.0005, 22.0025).unwrap());
        assert_eq!(mosaic.sample(in_a), Some(Rgb([200, 10, 10])));
        assert_eq!(mosaic.sample(hole), None);
        assert_eq!(mosaic.sample(in_b), Some(Rgb([10, 200, 10])));
        assert!(!mosaic.covered(MapPx { x: -1.0, y: 3.0 }));
        // A missing tile is an error naming the file.
        let p = write(
            &d,
            "missing.csv",
            "h\nnope.png,60.0010,22.0000,60.0000,22.0010\n",
        );
        let err = Map::from_csv(&p)
            .unwrap()
            .mosaic(Metres(2.0), |_| {})
            .unwrap_err();
        assert!(err.to_string().contains("nope.png"), "{err}");
    }
}
