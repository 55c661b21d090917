//! The page's basemap: the map's own imagery cut into XYZ (Web Mercator, 256 px) tiles on
//! request, so the operator's map works offline, over the same imagery the drones are matched
//! against.

use image::{ImageFormat, Rgba, RgbaImage};
use std::io::Cursor;
use wildfix_engine::map::{Map, MapPx, Mosaic};
use wildfix_engine::EngineError;
use wildfix_geo::{LatLon, Metres};

/// Tile side, pixels (the XYZ convention).
const TILE: u32 = 256;
/// Deepest zoom served (about 3 cm/px at the equator: beyond any satellite imagery).
pub const MAX_ZOOM: u8 = 22;
/// Finest resolution kept for the basemap: enough for an operator's view, a quarter of the
/// memory of the matcher's 0.135 m/px sample imagery.
const FINEST_GSD_M: f64 = 0.25;
/// Pixels of the finest level at most (RGB: 96 MB); a larger area gets a coarser finest level.
const MAX_LEVEL_PIXELS: f64 = 32e6;
/// Web Mercator ground resolution at zoom 0 on the equator, metres per pixel.
const ZOOM0_GSD_M: f64 = 156_543.033_928;

/// The imagery at resolutions 4x apart, finest first, down to under 1024 px across.
pub struct Basemap {
    levels: Vec<Mosaic>,
    bounds: (LatLon, LatLon),
}

impl Basemap {
    /// Paints `map` at the basemap's resolutions.
    pub fn new(map: &Map) -> Result<Self, EngineError> {
        let (nw, se) = map.bounds();
        let georef = map.georef(Metres(1.0));
        let area_m2 = f64::from(georef.width) * f64::from(georef.height);
        let mut gsd = FINEST_GSD_M.max((area_m2 / MAX_LEVEL_PIXELS).sqrt());
        let mut levels = Vec::new();
        loop {
            let mosaic = map.mosaic(Metres(gsd), |_| {})?;
            let small = mosaic.georef.width.max(mosaic.georef.height) < 1024;
            levels.push(mosaic);
            if small {
                break;
            }
            gsd *= 4.0;
        }
        Ok(Self {
            levels,
            bounds: (nw, se),
        })
    }

    /// North-west and south-east corners of the imagery.
    pub fn bounds(&self) -> (LatLon, LatLon) {
        self.bounds
    }

    /// The first zoom whose tiles are at least as fine as the finest level at the map's
    /// centre: deeper tiles would only enlarge it.
    pub fn native_zoom(&self) -> u8 {
        let (nw, se) = self.bounds;
        let centre = ((nw.lat_deg() + se.lat_deg()) / 2.0).to_radians();
        let finest = self.levels[0].georef.gsd().0;
        let zoom = (ZOOM0_GSD_M * centre.cos() / finest).log2().ceil();
        zoom.clamp(0.0, f64::from(MAX_ZOOM)) as u8
    }

    /// Tile `z/x/y` as PNG (transparent where there is no imagery); `None` for a tile
    /// outside the imagery or the zoom range.
    pub fn tile(&self, z: u8, x: u32, y: u32) -> Option<Vec<u8>> {
        let n = 1u64 << z.min(MAX_ZOOM);
        if z > MAX_ZOOM || u64::from(x) >= n || u64::from(y) >= n {
            return None;
        }
        let n = n as f64;
        let lon = |px: f64| px / n * 360.0 - 180.0;
        let lat = |py: f64| {
            (std::f64::consts::PI * (1.0 - 2.0 * py / n))
                .sinh()
                .atan()
                .to_degrees()
        };
        let (west, east) = (lon(f64::from(x)), lon(f64::from(x) + 1.0));
        let (north, south) = (lat(f64::from(y)), lat(f64::from(y) + 1.0));
        let (nw, se) = self.bounds;
        if west > se.lon_deg()
            || east < nw.lon_deg()
            || north < se.lat_deg()
            || south > nw.lat_deg()
        {
            return None;
        }
        // The coarsest level still at least as fine as the tile's pixels.
        let centre = ((north + south) / 2.0).to_radians();
        let tile_gsd = ZOOM0_GSD_M * centre.cos() / n;
        let mosaic = self
            .levels
            .iter()
            .rev()
            .find(|m| m.georef.gsd().0 <= tile_gsd)
            .unwrap_or(&self.levels[0]);
        let mut out = RgbaImage::new(TILE, TILE);
        for (px, py, pixel) in out.enumerate_pixels_mut() {
            let tx = f64::from(x) + (f64::from(px) + 0.5) / f64::from(TILE);
            let ty = f64::from(y) + (f64::from(py) + 0.5) / f64::from(TILE);
            let Ok(at) = LatLon::new(lat(ty), lon(tx)) else {
                continue;
            };
            let MapPx { x: mx, y: my } = mosaic.georef.to_px(at);
            if let Some(rgb) = mosaic.sample(MapPx { x: mx, y: my }) {
                *pixel = Rgba([rgb[0], rgb[1], rgb[2], 255]);
            }
        }
        let mut png = Vec::new();
        out.write_to(&mut Cursor::new(&mut png), ImageFormat::Png)
            .ok()?;
        Some(png)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use wildfix_engine::map::MapSpec;

    #[test]
    fn tiles_over_the_sample_map_and_none_elsewhere() {
        let csv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/sample/map/map.csv");
        let map = Map::open(&MapSpec::path(csv)).unwrap();
        let basemap = Basemap::new(&map).unwrap();
        let (nw, se) = basemap.bounds();
        let centre = LatLon::new(
            (nw.lat_deg() + se.lat_deg()) / 2.0,
            (nw.lon_deg() + se.lon_deg()) / 2.0,
        )
        .unwrap();
        // The zoom-17 tile over the map's centre (about 0.9 m/px at 60 deg N).
        let z = 17u8;
        let n = f64::from(1u32 << z);
        let x = ((centre.lon_deg() + 180.0) / 360.0 * n) as u32;
        let lat = centre.lat_deg().to_radians();
        let y =
            ((1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n) as u32;
        let png = basemap.tile(z, x, y).expect("a tile over the map");
        let tile = image::load_from_memory(&png).unwrap().to_rgba8();
        assert_eq!(tile.dimensions(), (TILE, TILE));
        let opaque = tile.pixels().filter(|p| p[3] == 255).count();
        assert!(
            opaque > (TILE * TILE / 2) as usize,
            "imagery painted: {opaque}"
        );
        assert!(basemap.tile(z, 0, 0).is_none(), "far away");
        assert!(basemap.tile(MAX_ZOOM + 1, 0, 0).is_none());
        assert!(basemap.tile(3, 8, 0).is_none(), "x beyond the zoom");
        // 0.25 m/px at 60.4 deg N: zoom 19 (0.15 m/px) is the first at least as fine.
        assert_eq!(basemap.native_zoom(), 19);
    }
}
