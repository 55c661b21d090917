//! The terrain model: ground height above mean sea level under a position, from an SRTM `.hgt`
//! tile or a GeoTIFF DEM in any EPSG CRS, and the altitude of a photo above that ground.
//!
//! Drones report altitude above their take-off point (DJI `RelativeAltitude`, PX4's local
//! altitude) or above sea level; the engine needs it above the ground it looks at, which on a
//! slope differs by tens of metres and changes the photo's scale as much.

use std::path::Path;

use crate::map::crs::{Crs, WGS84};
use crate::map::raster::{GeoTransform, RasterGeoref};
use crate::map::GeoTiffSource;
use crate::EngineError;
use wildfix_geo::{LatLon, Metres};

/// Most posts read from one terrain file (an f32 each).
const MAX_POSTS: u64 = 100_000_000;
/// SRTM's void value.
const HGT_VOID: i16 = -32768;

/// What a photo's altitude is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AltitudeRef {
    /// Above the ground under the drone (what the engine assumes without a terrain model).
    #[default]
    Ground,
    /// Above the take-off point (DJI `RelativeAltitude`, a barometer zeroed at take-off).
    TakeOff,
    /// Above mean sea level.
    Msl,
}

impl std::str::FromStr for AltitudeRef {
    type Err = EngineError;

    fn from_str(s: &str) -> Result<Self, EngineError> {
        match s {
            "ground" => Ok(Self::Ground),
            "takeoff" => Ok(Self::TakeOff),
            "msl" => Ok(Self::Msl),
            _ => Err(EngineError::Invalid(format!(
                "altitude reference `{s}`: expected ground, takeoff or msl"
            ))),
        }
    }
}

/// A grid of ground heights, posts at pixel centres.
pub struct Dem {
    georef: RasterGeoref,
    inverse: GeoTransform,
    crs: Crs,
    /// Heights, rows from the north; NaN at voids.
    posts: Vec<f32>,
}

impl std::fmt::Debug for Dem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Dem({}x{} posts, {:?})",
            self.georef.width, self.georef.height, self.crs
        )
    }
}

impl Dem {
    /// Reads an SRTM `.hgt` tile (named by its south-west corner, e.g. `N60E022.hgt`; 1201 or
    /// 3601 posts a side) or a one-band GeoTIFF DEM.
    pub fn open(path: &Path) -> Result<Self, EngineError> {
        let is_hgt = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("hgt"));
        let (georef, posts) = if is_hgt {
            read_hgt(path)?
        } else {
            let source = GeoTiffSource::open(path)?;
            let posts = source.read_band(MAX_POSTS)?;
            (source.georef, posts)
        };
        let bad = |why: &str| EngineError::Map(format!("{}: {why}", path.display()));
        let inverse = georef
            .transform
            .inverse()
            .ok_or_else(|| bad("singular geotransform"))?;
        if posts.len() != georef.width as usize * georef.height as usize {
            return Err(bad("post count does not match the size"));
        }
        Ok(Self {
            crs: Crs::from_epsg(georef.epsg)?,
            georef,
            inverse,
            posts,
        })
    }

    /// Ground height above mean sea level at `p`, bilinear between the four posts around it;
    /// `None` outside the model or next to a void.
    pub fn height(&self, p: LatLon) -> Option<Metres> {
        let (x, y) = self.crs.from_latlon(p).ok()?;
        let (col, row) = self.inverse.apply(x, y);
        let (w, h) = (self.georef.width as usize, self.georef.height as usize);
        // Posts on the outer edge count as inside despite rounding in the projection.
        let inside = |t: f64, n: usize| (-1e-6..=(n - 1) as f64 + 1e-6).contains(&t);
        let (u, v) = (col - 0.5, row - 0.5);
        if !(inside(u, w) && inside(v, h)) {
            return None;
        }
        let (u, v) = (u.clamp(0.0, (w - 1) as f64), v.clamp(0.0, (h - 1) as f64));
        let (c0, r0) = (
            (u.floor() as usize).min(w.saturating_sub(2)),
            (v.floor() as usize).min(h.saturating_sub(2)),
        );
        let (fx, fy) = (u - c0 as f64, v - r0 as f64);
        let at = |c: usize, r: usize| {
            let z = *self.posts.get(r * w + c)?;
            z.is_finite().then_some(f64::from(z))
        };
        let (c1, r1) = ((c0 + 1).min(w - 1), (r0 + 1).min(h - 1));
        let z = (1.0 - fx) * (1.0 - fy) * at(c0, r0)?
            + fx * (1.0 - fy) * at(c1, r0)?
            + (1.0 - fx) * fy * at(c0, r1)?
            + fx * fy * at(c1, r1)?;
        Some(Metres(z))
    }
}

/// An SRTM tile: big-endian i16 rows from the north, the corner named by the file.
fn read_hgt(path: &Path) -> Result<(RasterGeoref, Vec<f32>), EngineError> {
    let bad = |why: String| EngineError::Map(format!("{}: {why}", path.display()));
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("")
        .to_ascii_uppercase();
    let corner = (|| {
        let (ns, rest) = name.split_at_checked(1)?;
        let (lat, rest) = rest.split_at_checked(2)?;
        let (ew, lon) = rest.split_at_checked(1)?;
        let lat: f64 = lat.parse().ok()?;
        let lon: f64 = lon.get(..3)?.parse().ok()?;
        let lat = match ns {
            "N" => lat,
            "S" => -lat,
            _ => return None,
        };
        let lon = match ew {
            "E" => lon,
            "W" => -lon,
            _ => return None,
        };
        Some((lat, lon))
    })()
    .ok_or_else(|| {
        bad("an SRTM tile is named by its south-west corner, e.g. N60E022.hgt".into())
    })?;
    let bytes = std::fs::read(path).map_err(|e| EngineError::io(path, e))?;
    let side = match bytes.len() {
        n if n == 1201 * 1201 * 2 => 1201,
        n if n == 3601 * 3601 * 2 => 3601,
        n => {
            return Err(bad(format!(
                "{n} bytes: an SRTM tile has 1201x1201 or 3601x3601 posts"
            )))
        }
    };
    let step = 1.0 / f64::from(side - 1);
    let georef = RasterGeoref {
        epsg: WGS84,
        // Posts lie on whole fractions of a degree: each is a pixel centre, as GDAL reads it.
        transform: GeoTransform([
            corner.1 - step / 2.0,
            step,
            0.0,
            corner.0 + 1.0 + step / 2.0,
            0.0,
            -step,
        ]),
        width: side,
        height: side,
    };
    let posts = bytes
        .chunks_exact(2)
        .map(|b| {
            let v = i16::from_be_bytes([b[0], b[1]]);
            if v == HGT_VOID {
                f32::NAN
            } else {
                f32::from(v)
            }
        })
        .collect();
    Ok((georef, posts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hgt_posts_are_read_at_their_corners_and_interpolated() {
        let dir = std::env::temp_dir().join(format!("wildfix-hgt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Height = row + 2 * col, one void post.
        let mut bytes = Vec::with_capacity(1201 * 1201 * 2);
        for r in 0..1201i32 {
            for c in 0..1201i32 {
                let v = if (r, c) == (600, 600) {
                    HGT_VOID
                } else {
                    ((r + 2 * c) % 30000) as i16
                };
                bytes.extend_from_slice(&v.to_be_bytes());
            }
        }
        let path = dir.join("S12W077.hgt");
        std::fs::write(&path, &bytes).unwrap();
        let dem = Dem::open(&path).unwrap();
        // North-west corner post: row 0, col 0 at 11 S, 77 W.
        let h = |lat, lon| dem.height(LatLon::new(lat, lon).unwrap()).map(|m| m.0);
        assert!((h(-11.0, -77.0).unwrap() - 0.0).abs() < 1e-6);
        // Half-way between posts (row 10, cols 20/21): 10 + 2 * 20.5.
        let lon = -77.0 + 20.5 / 1200.0;
        assert!((h(-11.0 - 10.0 / 1200.0, lon).unwrap() - 51.0).abs() < 1e-6);
        assert_eq!(h(-11.5, -76.5), None, "next to the void");
        assert_eq!(h(-10.0, -77.0), None, "outside");
        std::fs::write(dir.join("N60E022.hgt"), b"short").unwrap();
        assert!(Dem::open(&dir.join("N60E022.hgt")).is_err());
        std::fs::write(dir.join("nonsense.hgt"), &bytes).unwrap();
        let err = Dem::open(&dir.join("nonsense.hgt"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("south-west corner"), "{err}");
    }
}
