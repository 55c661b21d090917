//! The georeferenced map: its sources (WildNav's `map.csv`, GeoTIFF/COG orthophotos, XYZ or
//! MBTiles tile caches) and the mosaic they form.
//!
//! Whatever the sources' CRS, the mosaic's pixel grid is linear in longitude (x) and latitude
//! (y) over the whole map (as WildNav's eq. 3.1/3.2 for its tiles), so one [`Georef`]
//! converts between mosaic pixels and lat/lon everywhere and a photo straddling tiles or files
//! is just a photo over one image. Sources in a projected CRS are resampled into that grid
//! through their exact projection ([`raster`]). Holes stay holes: [`Mosaic::covered`] and
//! [`Map::covers`] say where imagery exists.

pub mod crs;
pub mod geotiff;
pub mod raster;
pub mod webtiles;
mod wildnav;

use std::path::{Path, PathBuf};

use image::{imageops, GrayImage, Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use crate::EngineError;
pub use geotiff::GeoTiffSource;
pub use webtiles::{TileStore, WebTileSource};
use wildfix_geo::{LatLon, Metres};
pub use wildnav::{Tile, TileSet};

/// Largest mosaic painted at once, in pixels: 1.6 GB with its coverage mask, 12 km² at
/// 0.175 m/px and 49 km² at 0.35 m/px.
pub const MAX_MOSAIC_PIXELS: u64 = 400_000_000;

/// A position in mosaic pixels (x right/east, y down/south) at the mosaic's ground sampling distance.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MapPx {
    /// Column, pixels from the mosaic's west edge.
    pub x: f64,
    /// Row, pixels from the mosaic's north edge.
    pub y: f64,
}

/// What `--map` names: one or more sources, and for tile caches the zoom and area to use.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MapSpec {
    /// `map.csv` files, GeoTIFF/COG files (`.tif`, `.tiff`), MBTiles files (`.mbtiles`) or XYZ
    /// tile folders, painted in this order (later ones on top where they overlap).
    pub paths: Vec<PathBuf>,
    /// Zoom of the tile caches (default: the only one an XYZ folder has, an MBTiles' deepest).
    pub zoom: Option<u8>,
    /// Area of the tile caches to use, (north-west, south-east) (default: all their tiles).
    pub bbox: Option<(LatLon, LatLon)>,
}

impl MapSpec {
    /// A spec of one path.
    pub fn path(path: impl Into<PathBuf>) -> Self {
        Self {
            paths: vec![path.into()],
            ..Self::default()
        }
    }
}

/// One source of imagery.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Source {
    /// WildNav's `map.csv` and its tiles.
    Tiles(TileSet),
    /// A GeoTIFF or COG orthophoto.
    GeoTiff(GeoTiffSource),
    /// An XYZ folder or MBTiles file at one zoom.
    WebTiles(WebTileSource),
}

impl Source {
    /// Opens `path` by its kind: a folder is an XYZ cache, otherwise by extension.
    pub fn open(path: &Path, spec: &MapSpec) -> Result<Self, EngineError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            _ if path.is_dir() => Ok(Self::WebTiles(WebTileSource::open(
                TileStore::Folder(path.to_path_buf()),
                spec.zoom,
                spec.bbox,
            )?)),
            Some("csv") => Ok(Self::Tiles(TileSet::from_csv(path)?)),
            Some("tif" | "tiff") => Ok(Self::GeoTiff(GeoTiffSource::open(path)?)),
            Some("mbtiles") => Ok(Self::WebTiles(WebTileSource::open(
                TileStore::MbTiles(path.to_path_buf()),
                spec.zoom,
                spec.bbox,
            )?)),
            _ => Err(EngineError::Map(format!(
                "{}: not a map source (expected a map.csv, a .tif/.tiff GeoTIFF, an .mbtiles \
                 file or an XYZ tile folder)",
                path.display()
            ))),
        }
    }

    /// Bounding box `(north-west, south-east)`.
    fn bounds(&self) -> (LatLon, LatLon) {
        match self {
            Self::Tiles(t) => t.bounds(),
            Self::GeoTiff(g) => ring_bounds(&g.footprint),
            Self::WebTiles(w) => ring_bounds(&w.footprint),
        }
    }

    /// True when `p` lies on this source's imagery (inside a tile or the raster's outline).
    fn covers(&self, p: LatLon) -> bool {
        match self {
            Self::Tiles(t) => t.covers(p),
            Self::GeoTiff(g) => raster::ring_contains(&g.footprint, p),
            Self::WebTiles(w) => raster::ring_contains(&w.footprint, p),
        }
    }

    fn paint(
        &self,
        georef: &Georef,
        image: &mut RgbImage,
        coverage: &mut GrayImage,
    ) -> Result<(), EngineError> {
        match self {
            Self::Tiles(t) => t.paint(georef, image, coverage),
            Self::GeoTiff(g) => {
                let crs = crs::Crs::from_epsg(g.georef.epsg)?;
                let (pixels, level) = g.read(&crs, georef.gsd().0)?;
                raster::paint(&pixels, &level, &crs, georef, image, coverage)
            }
            Self::WebTiles(w) => {
                let crs = crs::Crs::from_epsg(crs::WEB_MERCATOR)?;
                let (pixels, level) = w.read()?;
                raster::paint(&pixels, &level, &crs, georef, image, coverage)
            }
        }
    }

    /// The files whose content makes this source's imagery.
    pub fn files(&self) -> Vec<PathBuf> {
        match self {
            Self::Tiles(t) => t.tiles.iter().map(|tile| t.tile_path(tile)).collect(),
            Self::GeoTiff(g) => vec![g.path.clone()],
            Self::WebTiles(w) => w.files(),
        }
    }

    /// Ground resolution of the source's own pixels, metres (its finest tile's, for tiles;
    /// a GeoTIFF's full resolution, not an overview's).
    fn native_gsd(&self) -> Result<Metres, EngineError> {
        Ok(Metres(match self {
            Self::Tiles(t) => t.native_gsd()?.0,
            Self::GeoTiff(g) => g
                .georef
                .pixel_metres(&crs::Crs::from_epsg(g.georef.epsg)?)?,
            Self::WebTiles(w) => w
                .georef()
                .pixel_metres(&crs::Crs::from_epsg(crs::WEB_MERCATOR)?)?,
        }))
    }

    /// One line for logs and `build-map`'s report.
    pub fn describe(&self) -> String {
        match self {
            Self::Tiles(t) => format!("{} tiles of {}", t.tiles.len(), t.dir.display()),
            Self::GeoTiff(g) => format!(
                "{} ({}x{} px, EPSG:{}, {} overviews)",
                g.path.display(),
                g.georef.width,
                g.georef.height,
                g.georef.epsg,
                g.levels.len() - 1
            ),
            Self::WebTiles(w) => format!(
                "{} ({} tiles at zoom {})",
                w.store.path().display(),
                w.tiles.len(),
                w.zoom
            ),
        }
    }
}

fn ring_bounds(ring: &[LatLon]) -> (LatLon, LatLon) {
    let (mut n, mut w, mut s, mut e) = (f64::MIN, f64::MAX, f64::MAX, f64::MIN);
    for p in ring {
        (n, s) = (n.max(p.lat_deg()), s.min(p.lat_deg()));
        (w, e) = (w.min(p.lon_deg()), e.max(p.lon_deg()));
    }
    // The outline's points are valid positions, so their extremes are too.
    (
        LatLon::new(n, w).expect("valid by construction"),
        LatLon::new(s, e).expect("valid by construction"),
    )
}

/// A map: its sources of imagery.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Map {
    /// The sources, painted in this order.
    pub sources: Vec<Source>,
}

impl Map {
    /// Opens every source of `spec`.
    pub fn open(spec: &MapSpec) -> Result<Self, EngineError> {
        if spec.paths.is_empty() {
            return Err(EngineError::Map("no map source given".into()));
        }
        let sources = spec
            .paths
            .iter()
            .map(|p| Source::open(p, spec))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { sources })
    }

    /// Reads WildNav's `map.csv`.
    pub fn from_csv(path: &Path) -> Result<Self, EngineError> {
        Ok(Self {
            sources: vec![Source::Tiles(TileSet::from_csv(path)?)],
        })
    }

    /// The tiles when the map is one WildNav `map.csv` (what the thesis' per-tile baselines
    /// and the mirrored test maps work on).
    pub fn tile_set(&self) -> Option<&TileSet> {
        match self.sources.as_slice() {
            [Source::Tiles(t)] => Some(t),
            _ => None,
        }
    }

    /// The files whose content makes the map.
    pub fn files(&self) -> Vec<PathBuf> {
        self.sources.iter().flat_map(Source::files).collect()
    }

    /// True when `p` lies on imagery (inside some tile or raster outline; a GeoTIFF's no-data
    /// areas inside its outline count as covered here, not in the mosaic).
    pub fn covers(&self, p: LatLon) -> bool {
        self.sources.iter().any(|s| s.covers(p))
    }

    /// The bounding box of all sources: `(north-west, south-east)` corners.
    pub fn bounds(&self) -> (LatLon, LatLon) {
        let boxes: Vec<(LatLon, LatLon)> = self.sources.iter().map(Source::bounds).collect();
        let ring: Vec<LatLon> = boxes.iter().flat_map(|&(a, b)| [a, b]).collect();
        ring_bounds(&ring)
    }

    /// Ground resolution of the finest imagery among the sources, metres per pixel: what the
    /// finest pyramid level need not go below ([`crate::map_index::levels_for`]).
    pub fn native_gsd(&self) -> Result<Metres, EngineError> {
        self.sources
            .iter()
            .map(Source::native_gsd)
            .try_fold(Metres(f64::INFINITY), |finest, g| {
                g.map(|g| Metres(finest.0.min(g.0)))
            })
    }

    /// The mosaic grid at `gsd` metres per pixel spanning all sources.
    pub fn georef(&self, gsd: Metres) -> Georef {
        let (nw, se) = self.bounds();
        Georef::spanning(nw, se, gsd)
    }

    /// Whether the mosaic at `gsd` m/px is within [`MAX_MOSAIC_PIXELS`].
    pub fn mosaic_fits(&self, gsd: Metres) -> bool {
        let georef = self.georef(gsd);
        u64::from(georef.width) * u64::from(georef.height) <= MAX_MOSAIC_PIXELS
    }

    /// Paints every source into one RGB mosaic at `gsd` metres per pixel, reporting each
    /// source done. Uncovered pixels stay black and are reported by [`Mosaic::covered`].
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
        if !self.mosaic_fits(gsd) {
            return Err(EngineError::Map(format!(
                "mosaic of {}x{} px at {} m/px is beyond the {} MP held at once; use a coarser \
                 resolution",
                georef.width,
                georef.height,
                gsd.0,
                MAX_MOSAIC_PIXELS / 1_000_000
            )));
        }
        let mut image = RgbImage::new(georef.width, georef.height);
        let mut coverage = GrayImage::new(georef.width, georef.height);
        for (i, source) in self.sources.iter().enumerate() {
            source.paint(&georef, &mut image, &mut coverage)?;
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
    /// The grid at `gsd` metres per pixel spanning the box from `nw` to `se`, linear in
    /// lat/lon. Pixel scale is fixed at the box's central latitude: positions convert exactly
    /// everywhere, and the metric scale varies by 0.2% over 10 km north-south at 60 deg,
    /// which the matcher's scale tolerance absorbs.
    pub fn spanning(nw: LatLon, se: LatLon, gsd: Metres) -> Self {
        let (north, west, south, east) = (nw.lat_deg(), nw.lon_deg(), se.lat_deg(), se.lon_deg());
        let centre =
            LatLon::new((north + south) / 2.0, (west + east) / 2.0).expect("valid by construction");
        let (m_lat, m_lon) = centre.metres_per_degree();
        let px_per_deg_lat = m_lat / gsd.0;
        let px_per_deg_lon = m_lon / gsd.0;
        Self {
            north,
            west,
            px_per_deg_lat,
            px_per_deg_lon,
            gsd,
            width: ((east - west) * px_per_deg_lon).ceil() as u32,
            height: ((north - south) * px_per_deg_lat).ceil() as u32,
        }
    }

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
        let map = TileSet::from_csv(&p).unwrap();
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
            sources: vec![Source::Tiles(TileSet {
                dir: PathBuf::new(),
                tiles: vec![tile.clone()],
            })],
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
