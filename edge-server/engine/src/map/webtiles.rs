//! Web Mercator tile caches: an XYZ folder (`{z}/{x}/{y}.png|jpg`, rows from the north) or an
//! MBTiles file (SQLite, rows from the south: TMS). The tiles of one zoom inside a bounding box
//! are assembled into one EPSG:3857 raster whose geotransform follows from the tile numbers.

use std::path::{Path, PathBuf};

use image::{imageops, RgbaImage};
use rusqlite::{Connection, OpenFlags};
use serde::{Deserialize, Serialize};

use super::crs::{Crs, WEB_MERCATOR};
use super::raster::{GeoTransform, RasterGeoref};
use crate::EngineError;
use wildfix_geo::LatLon;

/// Half the Web Mercator world's side, metres.
const HALF_WORLD: f64 = 20_037_508.342_789_244;
/// Largest assembled block of tiles.
const MAX_TILE_PIXELS: u64 = 256_000_000;
/// Zoom levels of the Web Mercator tile scheme.
const MAX_ZOOM: u8 = 24;

/// Where the tiles are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum TileStore {
    /// `{z}/{x}/{y}.{png,jpg,jpeg}` under a folder.
    Folder(PathBuf),
    /// An MBTiles file.
    MbTiles(PathBuf),
}

impl TileStore {
    /// The folder or file.
    pub fn path(&self) -> &Path {
        match self {
            Self::Folder(p) | Self::MbTiles(p) => p,
        }
    }
}

/// One zoom of a tile cache inside a bounding box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WebTileSource {
    /// The cache.
    pub store: TileStore,
    /// Zoom level.
    pub zoom: u8,
    /// Tile columns `x0..=x1` and rows `y0..=y1` (XYZ rows, from the north) used.
    pub range: [u32; 4],
    /// The tiles present in the range, as `(x, y)` (XYZ rows).
    pub tiles: Vec<(u32, u32)>,
    /// Side of a tile, pixels.
    pub tile_px: u32,
    /// Outline of the range in lat/lon.
    pub footprint: Vec<LatLon>,
}

impl WebTileSource {
    /// Lists the tiles of `zoom` (or of the only zoom present; for MBTiles the deepest) within
    /// `bbox` (north-west, south-east).
    pub fn open(
        store: TileStore,
        zoom: Option<u8>,
        bbox: Option<(LatLon, LatLon)>,
    ) -> Result<Self, EngineError> {
        let path = store.path().to_path_buf();
        let bad = |why: String| EngineError::Map(format!("{}: {why}", path.display()));
        let by_zoom = match &store {
            TileStore::Folder(dir) => folder_tiles(dir).map_err(bad)?,
            TileStore::MbTiles(file) => mbtiles_tiles(file).map_err(bad)?,
        };
        let zooms: Vec<u8> = by_zoom.iter().map(|(z, _)| *z).collect();
        let zoom = match (zoom, &store) {
            (Some(z), _) if zooms.contains(&z) => z,
            (Some(z), _) => return Err(bad(format!("no tiles at zoom {z} (has {zooms:?})"))),
            (None, _) if zooms.len() == 1 => zooms[0],
            (None, TileStore::MbTiles(_)) if !zooms.is_empty() => *zooms.iter().max().unwrap(),
            (None, _) if zooms.is_empty() => return Err(bad("no tiles".into())),
            (None, _) => {
                return Err(bad(format!(
                    "tiles of mixed zoom {zooms:?}: choose one with --zoom"
                )))
            }
        };
        let mut tiles: Vec<(u32, u32)> = by_zoom
            .into_iter()
            .find(|(z, _)| *z == zoom)
            .map(|(_, t)| t)
            .unwrap_or_default();
        if let Some((nw, se)) = bbox {
            let (ax, ay) = tile_of(nw, zoom);
            let (bx, by) = tile_of(se, zoom);
            tiles.retain(|&(x, y)| (ax..=bx).contains(&x) && (ay..=by).contains(&y));
        }
        if tiles.is_empty() {
            return Err(bad(format!(
                "no tiles at zoom {zoom} inside the bounding box"
            )));
        }
        tiles.sort_unstable();
        let range = [
            tiles.iter().map(|t| t.0).min().unwrap(),
            tiles.iter().map(|t| t.0).max().unwrap(),
            tiles.iter().map(|t| t.1).min().unwrap(),
            tiles.iter().map(|t| t.1).max().unwrap(),
        ];
        let first = read_tile(
            &store,
            connect(&store).map_err(bad)?.as_ref(),
            zoom,
            tiles[0],
        )
        .map_err(bad)?;
        if first.width() != first.height() {
            return Err(bad(format!(
                "tile {zoom}/{}/{} is {}x{} px, not square",
                tiles[0].0,
                tiles[0].1,
                first.width(),
                first.height()
            )));
        }
        // In u64: the block of a wide range at a deep zoom overflows u32 pixels.
        let side = |a: u32, b: u32| u64::from(b - a + 1) * u64::from(first.width());
        let pixels = side(range[0], range[1]) * side(range[2], range[3]);
        if pixels > MAX_TILE_PIXELS {
            return Err(bad(format!(
                "{} MP of tiles at zoom {zoom}: more than {} MP; use a lower --zoom or a --bbox",
                pixels / 1_000_000,
                MAX_TILE_PIXELS / 1_000_000
            )));
        }
        let mut source = Self {
            store,
            zoom,
            range,
            tiles,
            tile_px: first.width(),
            footprint: Vec::new(),
        };
        let crs = Crs::from_epsg(WEB_MERCATOR)?;
        source.footprint = source.georef().footprint(&crs)?;
        Ok(source)
    }

    /// The assembled block's georeference (EPSG:3857).
    pub fn georef(&self) -> RasterGeoref {
        let [x0, x1, y0, y1] = self.range;
        let res = 2.0 * HALF_WORLD / (f64::from(self.tile_px) * 2f64.powi(i32::from(self.zoom)));
        let side = f64::from(self.tile_px) * res;
        RasterGeoref {
            epsg: WEB_MERCATOR,
            transform: GeoTransform([
                -HALF_WORLD + f64::from(x0) * side,
                res,
                0.0,
                HALF_WORLD - f64::from(y0) * side,
                0.0,
                -res,
            ]),
            width: (x1 - x0 + 1) * self.tile_px,
            height: (y1 - y0 + 1) * self.tile_px,
        }
    }

    /// The tiles assembled into one image (alpha 0 where a tile is missing or transparent).
    pub(crate) fn read(&self) -> Result<(RgbaImage, RasterGeoref), EngineError> {
        let bad = |why: String| EngineError::Map(format!("{}: {why}", self.store.path().display()));
        let georef = self.georef();
        let mut image = RgbaImage::new(georef.width, georef.height);
        let db = connect(&self.store).map_err(bad)?;
        for &(x, y) in &self.tiles {
            let tile = read_tile(&self.store, db.as_ref(), self.zoom, (x, y)).map_err(bad)?;
            if tile.dimensions() != (self.tile_px, self.tile_px) {
                return Err(bad(format!(
                    "tile {}/{x}/{y} is {}x{} px where the others are {} px: tiles of mixed \
                     size or zoom",
                    self.zoom,
                    tile.width(),
                    tile.height(),
                    self.tile_px
                )));
            }
            let ox = i64::from((x - self.range[0]) * self.tile_px);
            let oy = i64::from((y - self.range[2]) * self.tile_px);
            imageops::replace(&mut image, &tile, ox, oy);
        }
        Ok((image, georef))
    }

    /// Files whose content makes the map (the tiles, or the MBTiles file).
    pub fn files(&self) -> Vec<PathBuf> {
        match &self.store {
            TileStore::MbTiles(p) => vec![p.clone()],
            TileStore::Folder(dir) => self
                .tiles
                .iter()
                .filter_map(|&t| folder_tile_path(dir, self.zoom, t))
                .collect(),
        }
    }
}

/// The XYZ tile holding `p` at `zoom`.
fn tile_of(p: LatLon, zoom: u8) -> (u32, u32) {
    let n = 2f64.powi(i32::from(zoom));
    let x = (p.lon_deg() + 180.0) / 360.0 * n;
    let lat = p.lat_deg().to_radians();
    let y = (1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n;
    let clamp = |v: f64| v.floor().clamp(0.0, n - 1.0) as u32;
    (clamp(x), clamp(y))
}

const TILE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

fn folder_tile_path(dir: &Path, zoom: u8, (x, y): (u32, u32)) -> Option<PathBuf> {
    TILE_EXTENSIONS
        .iter()
        .map(|e| dir.join(format!("{zoom}/{x}/{y}.{e}")))
        .find(|p| p.is_file())
}

/// Numeric entries of a folder.
fn numbered(dir: &Path) -> Result<Vec<(u32, PathBuf)>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut out = Vec::new();
    for entry in entries.flatten() {
        let path = entry.path();
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if let Ok(n) = stem.parse::<u32>() {
            out.push((n, path));
        }
    }
    Ok(out)
}

/// Tile numbers `(x, y)` (XYZ rows) present at each zoom, by increasing zoom.
type TilesByZoom = Vec<(u8, Vec<(u32, u32)>)>;

/// Tiles of an XYZ folder by zoom.
fn folder_tiles(dir: &Path) -> Result<TilesByZoom, String> {
    let mut by_zoom = Vec::new();
    for (z, zdir) in numbered(dir)? {
        if !zdir.is_dir() || z > u32::from(MAX_ZOOM) {
            continue;
        }
        let mut tiles = Vec::new();
        for (x, xdir) in numbered(&zdir)? {
            if !xdir.is_dir() {
                continue;
            }
            for (y, file) in numbered(&xdir)? {
                let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("");
                if TILE_EXTENSIONS.iter().any(|t| ext.eq_ignore_ascii_case(t)) {
                    if x >= 1 << z || y >= 1 << z {
                        return Err(format!("tile {z}/{x}/{y} is outside the tile scheme"));
                    }
                    tiles.push((x, y));
                }
            }
        }
        if !tiles.is_empty() {
            by_zoom.push((z as u8, tiles));
        }
    }
    by_zoom.sort_by_key(|(z, _)| *z);
    if by_zoom.is_empty() {
        return Err("no {z}/{x}/{y}.png|jpg tiles: not an XYZ tile folder".into());
    }
    Ok(by_zoom)
}

fn open_mbtiles(file: &Path) -> Result<Connection, String> {
    let not = |why: String| format!("not an MBTiles file: {why}");
    if std::fs::metadata(file).map_err(|e| e.to_string())?.len() == 0 {
        return Err(not("the file is empty".into()));
    }
    Connection::open_with_flags(file, OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| not(e.to_string()))
}

/// Tiles of an MBTiles file by zoom (rows converted from TMS to XYZ).
fn mbtiles_tiles(file: &Path) -> Result<TilesByZoom, String> {
    let db = open_mbtiles(file)?;
    let mut stmt = db
        .prepare("SELECT zoom_level, tile_column, tile_row FROM tiles ORDER BY zoom_level")
        .map_err(|e| format!("not an MBTiles file: {e}"))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
            ))
        })
        .map_err(|e| e.to_string())?;
    let mut by_zoom: TilesByZoom = Vec::new();
    for row in rows {
        let (z, x, tms_y) = row.map_err(|e| e.to_string())?;
        let n = 1i64 << z.clamp(0, i64::from(MAX_ZOOM));
        if !(0..=i64::from(MAX_ZOOM)).contains(&z)
            || !(0..n).contains(&x)
            || !(0..n).contains(&tms_y)
        {
            return Err(format!("tile {z}/{x}/{tms_y} is outside the tile scheme"));
        }
        let (z, x, y) = (z as u8, x as u32, (n - 1 - tms_y) as u32);
        match by_zoom.last_mut() {
            Some((lz, tiles)) if *lz == z => tiles.push((x, y)),
            _ => by_zoom.push((z, vec![(x, y)])),
        }
    }
    Ok(by_zoom)
}

/// An open MBTiles database, when the store is one (one connection for all its tiles).
fn connect(store: &TileStore) -> Result<Option<Connection>, String> {
    match store {
        TileStore::Folder(_) => Ok(None),
        TileStore::MbTiles(file) => open_mbtiles(file).map(Some),
    }
}

fn read_tile(
    store: &TileStore,
    db: Option<&Connection>,
    zoom: u8,
    (x, y): (u32, u32),
) -> Result<RgbaImage, String> {
    let bytes = match (store, db) {
        (TileStore::Folder(dir), _) => {
            let path = folder_tile_path(dir, zoom, (x, y))
                .ok_or_else(|| format!("tile {zoom}/{x}/{y} is missing"))?;
            std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?
        }
        (TileStore::MbTiles(_), None) => return Err("MBTiles read without its database".into()),
        (TileStore::MbTiles(_), Some(db)) => {
            let tms_y = (1u32 << zoom) - 1 - y;
            db.query_row(
                "SELECT tile_data FROM tiles WHERE zoom_level = ?1 AND tile_column = ?2 AND tile_row = ?3",
                (zoom, x, tms_y),
                |r| r.get::<_, Vec<u8>>(0),
            )
            .map_err(|e| format!("tile {zoom}/{x}/{y}: {e}"))?
        }
    };
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(4096);
    limits.max_image_height = Some(4096);
    reader.limits(limits);
    Ok(reader
        .decode()
        .map_err(|e| format!("tile {zoom}/{x}/{y}: {e}"))?
        .to_rgba8())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_numbers_and_georef_agree() {
        // The tile holding Turku's harbour at zoom 18, and that tile's bounds contain the point.
        let p = LatLon::new(60.4032, 22.4623).unwrap();
        let (x, y) = tile_of(p, 18);
        let source = WebTileSource {
            store: TileStore::Folder(PathBuf::new()),
            zoom: 18,
            range: [x, x, y, y],
            tiles: vec![(x, y)],
            tile_px: 256,
            footprint: Vec::new(),
        };
        let crs = Crs::from_epsg(WEB_MERCATOR).unwrap();
        let g = source.georef();
        let nw = g.to_latlon(&crs, 0.0, 0.0).unwrap();
        let se = g.to_latlon(&crs, 256.0, 256.0).unwrap();
        assert!(nw.lat_deg() > p.lat_deg() && p.lat_deg() > se.lat_deg());
        assert!(nw.lon_deg() < p.lon_deg() && p.lon_deg() < se.lon_deg());
        // 0.597 m/px at the equator at zoom 18, times cos(latitude).
        let m = g.pixel_metres(&crs).unwrap();
        assert!(
            (m - 0.5972 * 60.4032f64.to_radians().cos()).abs() < 0.002,
            "{m}"
        );
    }

    #[test]
    fn empty_and_mixed_stores_are_clear_errors() {
        let d = std::env::temp_dir().join(format!("wildfix-tiles-{}", std::process::id()));
        std::fs::create_dir_all(d.join("17/1")).unwrap();
        std::fs::create_dir_all(d.join("18/3")).unwrap();
        let tile = RgbaImage::new(256, 256);
        tile.save(d.join("17/1/2.png")).unwrap();
        tile.save(d.join("18/3/4.png")).unwrap();
        let err = WebTileSource::open(TileStore::Folder(d.clone()), None, None).unwrap_err();
        assert!(err.to_string().contains("mixed zoom [17, 18]"), "{err}");
        let one = WebTileSource::open(TileStore::Folder(d.clone()), Some(18), None).unwrap();
        assert_eq!((one.range, one.tile_px), ([3, 3, 4, 4], 256));
        let empty = d.join("empty.mbtiles");
        std::fs::write(&empty, b"").unwrap();
        let err = WebTileSource::open(TileStore::MbTiles(empty), None, None).unwrap_err();
        assert!(err.to_string().contains("not an MBTiles file"), "{err}");
    }

    #[test]
    fn tile_numbers_beyond_the_zoom_are_refused() {
        let d = std::env::temp_dir().join(format!("wildfix-tiles-far-{}", std::process::id()));
        std::fs::create_dir_all(d.join("3/4000000000")).unwrap();
        RgbaImage::new(256, 256)
            .save(d.join("3/4000000000/1.png"))
            .unwrap();
        let err = WebTileSource::open(TileStore::Folder(d), None, None).unwrap_err();
        assert!(err.to_string().contains("outside the tile scheme"), "{err}");
    }
}
