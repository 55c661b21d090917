//! Georeferenced rasters in any CRS (GeoTIFF, assembled web tiles) and their resampling into
//! the map's mosaic grid.
//!
//! The mosaic stays linear in lat/lon (one [`Georef`] for the whole map); a raster in UTM or
//! Web Mercator is painted into it by inverse mapping: mosaic pixel -> lat/lon -> source CRS ->
//! source pixel (through the inverse of the affine geotransform, rotation terms included),
//! sampled bilinearly. The exact projection is evaluated on a grid every `GRID` mosaic pixels
//! and interpolated in between: over 16 pixels at < 3 m/px the projections' curvature is far
//! below a millimetre.

use std::num::NonZeroUsize;

use image::{imageops, GrayImage, RgbImage, RgbaImage};
use serde::{Deserialize, Serialize};

use super::crs::Crs;
use super::{Georef, MapPx};
use crate::EngineError;
use wildfix_geo::LatLon;

/// Spacing of the exactly projected grid, mosaic pixels.
const GRID: u32 = 16;
/// Points per side of a raster's footprint polygon (its edges are curves in lat/lon).
const FOOTPRINT_STEPS: u32 = 8;

/// GDAL's affine geotransform: `x = c0 + col c1 + row c2`, `y = c3 + col c4 + row c5`, with
/// `(col, row)` continuous pixel coordinates, `(0, 0)` the top-left corner of the first pixel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoTransform(pub [f64; 6]);

impl GeoTransform {
    /// Source coordinates of a pixel position.
    pub fn apply(&self, col: f64, row: f64) -> (f64, f64) {
        let c = &self.0;
        (
            c[0] + col * c[1] + row * c[2],
            c[3] + col * c[4] + row * c[5],
        )
    }

    /// The transform from source coordinates back to pixels; `None` when singular.
    pub fn inverse(&self) -> Option<Self> {
        let c = &self.0;
        let det = c[1] * c[5] - c[2] * c[4];
        if !(det.is_finite() && det.abs() > 1e-300) {
            return None;
        }
        let (a, b, d, e) = (c[5] / det, -c[2] / det, -c[4] / det, c[1] / det);
        Some(Self([
            -(a * c[0] + b * c[3]),
            a,
            b,
            -(d * c[0] + e * c[3]),
            d,
            e,
        ]))
    }

    /// The same georeference for pixels `sx` x `sy` times larger (an overview, a resize).
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        let c = &self.0;
        Self([c[0], c[1] * sx, c[2] * sy, c[3], c[4] * sx, c[5] * sy])
    }
}

/// Where a raster lies: its CRS, its geotransform and its size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RasterGeoref {
    /// EPSG code of the source CRS.
    pub epsg: u16,
    /// Pixel -> source coordinates.
    pub transform: GeoTransform,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl RasterGeoref {
    /// The WGS-84 position of a continuous pixel position.
    pub fn to_latlon(&self, crs: &Crs, col: f64, row: f64) -> Result<LatLon, EngineError> {
        let (x, y) = self.transform.apply(col, row);
        crs.to_latlon(x, y)
    }

    /// The raster's outline in lat/lon, `FOOTPRINT_STEPS` points per side, clockwise from
    /// the top-left corner.
    pub fn footprint(&self, crs: &Crs) -> Result<Vec<LatLon>, EngineError> {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let n = FOOTPRINT_STEPS;
        let t = |i: u32| f64::from(i) / f64::from(n);
        let mut ring = Vec::with_capacity(4 * n as usize);
        for i in 0..n {
            ring.push(self.to_latlon(crs, t(i) * w, 0.0)?);
        }
        for i in 0..n {
            ring.push(self.to_latlon(crs, w, t(i) * h)?);
        }
        for i in 0..n {
            ring.push(self.to_latlon(crs, w - t(i) * w, h)?);
        }
        for i in 0..n {
            ring.push(self.to_latlon(crs, 0.0, h - t(i) * h)?);
        }
        Ok(ring)
    }

    /// Ground size of a pixel at the raster's centre, metres (the mean of its two sides).
    pub fn pixel_metres(&self, crs: &Crs) -> Result<f64, EngineError> {
        let (c, r) = (f64::from(self.width) / 2.0, f64::from(self.height) / 2.0);
        let o = self.to_latlon(crs, c, r)?;
        let dx = o.haversine(self.to_latlon(crs, c + 1.0, r)?).0;
        let dy = o.haversine(self.to_latlon(crs, c, r + 1.0)?).0;
        Ok((dx + dy) / 2.0)
    }
}

/// True when `p` lies inside the polygon `ring` (lat/lon, even-odd rule; fine for the small,
/// convex-ish outlines of map rasters away from the antimeridian).
pub(crate) fn ring_contains(ring: &[LatLon], p: LatLon) -> bool {
    let (x, y) = (p.lon_deg(), p.lat_deg());
    let mut inside = false;
    for (i, a) in ring.iter().enumerate() {
        let b = ring[(i + 1) % ring.len()];
        let (ax, ay, bx, by) = (a.lon_deg(), a.lat_deg(), b.lon_deg(), b.lat_deg());
        if (ay > y) != (by > y) && x < ax + (y - ay) * (bx - ax) / (by - ay) {
            inside = !inside;
        }
    }
    inside
}

/// Paints `image` (alpha 0 = no data), georeferenced by `georef` in `crs`, into the mosaic:
/// every mosaic pixel whose centre falls on data gets its bilinear sample and is marked
/// covered. A raster much finer than the mosaic is first reduced with a triangle filter, so the
/// mosaic does not alias.
pub(crate) fn paint(
    image: &RgbaImage,
    georef: &RasterGeoref,
    crs: &Crs,
    grid: &Georef,
    out: &mut RgbImage,
    coverage: &mut GrayImage,
) -> Result<(), EngineError> {
    let ratio = grid.gsd().0 / georef.pixel_metres(crs)?;
    let reduced;
    let (image, transform) = if ratio > 1.5 {
        let w = ((f64::from(image.width()) / ratio).round() as u32).max(1);
        let h = ((f64::from(image.height()) / ratio).round() as u32).max(1);
        reduced = imageops::resize(image, w, h, imageops::FilterType::Triangle);
        let sx = f64::from(georef.width) / f64::from(w);
        let sy = f64::from(georef.height) / f64::from(h);
        (&reduced, georef.transform.scaled(sx, sy))
    } else {
        (image, georef.transform)
    };
    let inverse = transform.inverse().ok_or_else(|| {
        EngineError::Map("the raster's geotransform is singular (zero pixel size)".into())
    })?;
    // Mosaic pixels the raster can reach.
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in georef.footprint(crs)? {
        let q = grid.to_px(p);
        (x0, y0, x1, y1) = (x0.min(q.x), y0.min(q.y), x1.max(q.x), y1.max(q.y));
    }
    let clamp = |v: f64, hi: u32| v.clamp(0.0, f64::from(hi)) as u32;
    let (x0, x1) = (clamp(x0.floor(), grid.width), clamp(x1.ceil(), grid.width));
    let (y0, y1) = (
        clamp(y0.floor(), grid.height),
        clamp(y1.ceil(), grid.height),
    );
    if x0 >= x1 || y0 >= y1 {
        return Ok(());
    }
    // Source pixel of mosaic pixel centres on the coarse grid (None where projection fails).
    let (nx, ny) = ((x1 - x0).div_ceil(GRID) + 1, (y1 - y0).div_ceil(GRID) + 1);
    let mut nodes = Vec::with_capacity((nx * ny) as usize);
    for gy in 0..ny {
        for gx in 0..nx {
            let px = MapPx {
                x: f64::from(x0 + gx * GRID) + 0.5,
                y: f64::from(y0 + gy * GRID) + 0.5,
            };
            nodes.push(
                grid.to_latlon(px)
                    .and_then(|p| crs.from_latlon(p).ok())
                    .map(|(x, y)| inverse.apply(x, y)),
            );
        }
    }
    let node = |gx: u32, gy: u32| nodes[(gy * nx + gx) as usize];
    let source_px = |x: u32, y: u32| -> Option<(f64, f64)> {
        let (gx, gy) = ((x - x0) / GRID, (y - y0) / GRID);
        let (fx, fy) = (
            f64::from((x - x0) % GRID) / f64::from(GRID),
            f64::from((y - y0) % GRID) / f64::from(GRID),
        );
        let (a, b) = (node(gx, gy)?, node((gx + 1).min(nx - 1), gy)?);
        let (c, d) = (
            node(gx, (gy + 1).min(ny - 1))?,
            node((gx + 1).min(nx - 1), (gy + 1).min(ny - 1))?,
        );
        let lerp = |p: f64, q: f64, t: f64| p + (q - p) * t;
        Some((
            lerp(lerp(a.0, b.0, fx), lerp(c.0, d.0, fx), fy),
            lerp(lerp(a.1, b.1, fx), lerp(c.1, d.1, fx), fy),
        ))
    };
    let width = grid.width as usize;
    let threads = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
    let rows = (y1 - y0) as usize;
    let per = rows.div_ceil(threads);
    let out_rows = &mut out.as_mut()[y0 as usize * width * 3..y1 as usize * width * 3];
    let cov_rows = &mut coverage.as_mut()[y0 as usize * width..y1 as usize * width];
    std::thread::scope(|scope| {
        for (chunk, (rgb, cov)) in out_rows
            .chunks_mut(per * width * 3)
            .zip(cov_rows.chunks_mut(per * width))
            .enumerate()
        {
            let source_px = &source_px;
            scope.spawn(move || {
                for (r, (rgb_row, cov_row)) in rgb
                    .chunks_mut(width * 3)
                    .zip(cov.chunks_mut(width))
                    .enumerate()
                {
                    let y = y0 + (chunk * per + r) as u32;
                    for x in x0..x1 {
                        if let Some(c) = source_px(x, y).and_then(|(c, r)| sample(image, c, r)) {
                            rgb_row[x as usize * 3..x as usize * 3 + 3].copy_from_slice(&c);
                            cov_row[x as usize] = 255;
                        }
                    }
                }
            });
        }
    });
    Ok(())
}

/// Bilinear RGB sample at a continuous pixel position; `None` off the raster or when any of the
/// four taps is (partly) no data, so hole edges do not bleed into the mosaic.
fn sample(image: &RgbaImage, col: f64, row: f64) -> Option<[u8; 3]> {
    let (w, h) = (f64::from(image.width()), f64::from(image.height()));
    if !(0.0..w).contains(&col) || !(0.0..h).contains(&row) {
        return None;
    }
    // Pixel centres are at +0.5; clamp the taps at the border.
    let (x, y) = (
        (col - 0.5).clamp(0.0, w - 1.0),
        (row - 0.5).clamp(0.0, h - 1.0),
    );
    let (xa, ya) = (x.floor() as u32, y.floor() as u32);
    let (xb, yb) = (
        (xa + 1).min(image.width() - 1),
        (ya + 1).min(image.height() - 1),
    );
    let (fx, fy) = ((x - f64::from(xa)) as f32, (y - f64::from(ya)) as f32);
    let taps = [
        (image.get_pixel(xa, ya), (1.0 - fx) * (1.0 - fy)),
        (image.get_pixel(xb, ya), fx * (1.0 - fy)),
        (image.get_pixel(xa, yb), (1.0 - fx) * fy),
        (image.get_pixel(xb, yb), fx * fy),
    ];
    if taps.iter().any(|(p, _)| p[3] < 255) {
        return None;
    }
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let v: f32 = taps.iter().map(|(p, wt)| f32::from(p[c]) * wt).sum();
        *o = v.round().clamp(0.0, 255.0) as u8;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgba;

    #[test]
    fn geotransform_inverse_with_rotation() {
        let t = GeoTransform([500_000.0, 0.3, 0.05, 6_700_000.0, 0.04, -0.3]);
        let inv = t.inverse().unwrap();
        let (x, y) = t.apply(123.25, 456.5);
        let (c, r) = inv.apply(x, y);
        assert!((c - 123.25).abs() < 1e-6 && (r - 456.5).abs() < 1e-6);
        assert!(GeoTransform([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .inverse()
            .is_none());
    }

    #[test]
    fn ring_contains_inside_and_outside() {
        let ring: Vec<LatLon> = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
            .iter()
            .map(|&(la, lo)| LatLon::new(la, lo).unwrap())
            .collect();
        assert!(ring_contains(&ring, LatLon::new(0.5, 0.5).unwrap()));
        assert!(!ring_contains(&ring, LatLon::new(1.5, 0.5).unwrap()));
    }

    #[test]
    fn paints_a_utm_raster_into_the_lat_lon_mosaic_keeping_holes() {
        // A 200 x 100 px UTM 34N raster at 1 m/px near 60.4 N: left half red, right half no data.
        let crs = Crs::from_epsg(32634).unwrap();
        let mut img = RgbaImage::from_pixel(200, 100, Rgba([200, 10, 10, 255]));
        for y in 0..100 {
            for x in 100..200 {
                img.put_pixel(x, y, Rgba([0, 0, 0, 0]));
            }
        }
        let georef = RasterGeoref {
            epsg: 32634,
            transform: GeoTransform([580_000.0, 1.0, 0.0, 6_697_000.0, 0.0, -1.0]),
            width: 200,
            height: 100,
        };
        let nw = georef.to_latlon(&crs, -20.0, -20.0).unwrap();
        let se = georef.to_latlon(&crs, 220.0, 120.0).unwrap();
        let grid = Georef::spanning(nw, se, wildfix_geo::Metres(1.0));
        let mut out = RgbImage::new(grid.width, grid.height);
        let mut cov = GrayImage::new(grid.width, grid.height);
        paint(&img, &georef, &crs, &grid, &mut out, &mut cov).unwrap();
        let at = |c: f64, r: f64| grid.to_px(georef.to_latlon(&crs, c, r).unwrap());
        let red = at(50.0, 50.0);
        assert_eq!(cov.get_pixel(red.x as u32, red.y as u32)[0], 255);
        assert_eq!(out.get_pixel(red.x as u32, red.y as u32).0, [200, 10, 10]);
        for (c, r) in [(150.0, 50.0), (-10.0, 50.0), (50.0, 110.0)] {
            let p = at(c, r);
            assert_eq!(cov.get_pixel(p.x as u32, p.y as u32)[0], 0, "({c}, {r})");
        }
    }
}
