//! The ground the camera's rays meet: flat, `altitude` below the camera, or the surface of a
//! terrain model (DEM) under a drone that flies at a height above its take-off point.
//!
//! A ray through a photo pixel meets flat ground `d` below the camera at `d` times its offset
//! per metre of drop. Over terrain the drop depends on where the ray lands, so it is found by
//! fixed-point iteration from the ground under the drone: `h <- dem(nadir + (top - h) * unit)`.
//! Each step shrinks the error by the slope along the ray times the ray's offset per metre,
//! under 0.2 for slopes to 10 deg within the field of view, so a few steps reach a centimetre.
//! Where the model has no height (a void, off its edge) the ray keeps the last height found:
//! flat ground at that height.

use wildfix_engine::camera::{Camera, PhotoPx};
use wildfix_engine::terrain::Dem;
use wildfix_engine::EngineError;
use wildfix_geo::{Attitude, EastNorth, LatLon, Metres};

/// Most fixed-point steps per ray; steep ground (the slope along the ray times its offset per
/// metre near 1) converges slowly or not at all, and keeps the last step's height.
const MAX_STEPS: usize = 8;
/// A ray has converged when a step changes its ground height by less than this, metres.
const CONVERGED_M: f64 = 0.01;
/// Closest a ray's ground may come to the camera's height, metres: ground above that (a
/// ridge in the line of sight, divergence) keeps the last height below it.
const MIN_DROP_M: f64 = 1.0;
/// Spacing of the height grid sampled from the DEM, metres: finer than SRTM's 30 m or a 10 m
/// national DEM, so the grid's own interpolation adds nothing visible, and coarse enough that
/// sampling the flight area (a few km^2) takes well under a second.
const GRID_SPACING_M: f64 = 2.5;
/// Most posts of the sampled grid (f32 each); a wider area gets a coarser spacing.
const MAX_GRID_POSTS: f64 = 4.0e6;

/// The camera of one photo: the point below it and its height.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Eye {
    /// The point below the drone (the truth position).
    pub(crate) nadir: LatLon,
    /// Ground height there above mean sea level (0 on flat ground).
    pub(crate) ground_msl: f64,
    /// The camera's height above that ground.
    pub(crate) agl: Metres,
}

impl Eye {
    /// A camera `agl` above flat ground.
    pub(crate) fn flat(nadir: LatLon, agl: Metres) -> Self {
        Self {
            nadir,
            ground_msl: 0.0,
            agl,
        }
    }
}

/// Where the rays land: flat ground, or a terrain surface.
pub(crate) enum Ground {
    Flat,
    Relief(Relief),
}

impl Ground {
    /// Where the ray through `px` meets the ground, as an offset from the point below the
    /// camera, and the camera's height above that point; `None` for rays above the horizon.
    pub(crate) fn hit(
        &self,
        camera: &Camera,
        px: PhotoPx,
        attitude: &Attitude,
        eye: &Eye,
    ) -> Option<(EastNorth, Metres)> {
        let relief = match self {
            // Exactly the flat computation, so flat sets render as they always have.
            Self::Flat => {
                return camera
                    .pixel_to_ground(px, attitude, eye.agl)
                    .map(|g| (g, eye.agl))
            }
            Self::Relief(r) => r,
        };
        let unit = camera.pixel_to_ground(px, attitude, Metres(1.0))?;
        let top = eye.ground_msl + eye.agl.0;
        let at = |drop: f64| EastNorth {
            east: Metres(unit.east.0 * drop),
            north: Metres(unit.north.0 * drop),
        };
        let mut h = eye.ground_msl;
        for _ in 0..MAX_STEPS {
            let Some(next) = eye
                .nadir
                .moved_by(at(top - h))
                .ok()
                .and_then(|p| relief.height(p))
                .filter(|&next| top - next >= MIN_DROP_M)
            else {
                break;
            };
            let step = (next - h).abs();
            h = next;
            if step < CONVERGED_M {
                break;
            }
        }
        Some((at(top - h), Metres(top - h)))
    }

    /// Ground height above mean sea level at `p`: 0 on flat ground, `None` where the terrain
    /// model has none.
    pub(crate) fn height(&self, p: LatLon) -> Option<f64> {
        match self {
            Self::Flat => Some(0.0),
            Self::Relief(r) => r.height(p),
        }
    }
}

/// Ground heights sampled from a DEM on a grid linear in lat/lon over the flight area. The
/// DEM's own lookup reprojects every point (UTM, ...); a photo casts a million rays of a few
/// steps each, so they read this grid instead.
pub(crate) struct Relief {
    /// Latitude and longitude of post (0, 0), the north-west one.
    north: f64,
    west: f64,
    /// Degrees between posts, southward and eastward.
    step_lat: f64,
    step_lon: f64,
    cols: usize,
    rows: usize,
    /// Row-major from the north; NaN where the DEM has no height.
    heights: Vec<f32>,
    lowest: f64,
    highest: f64,
}

impl Relief {
    /// `dem` sampled over the box from `south_west` to `north_east`.
    pub(crate) fn sample(
        dem: &Dem,
        south_west: LatLon,
        north_east: LatLon,
    ) -> Result<Self, EngineError> {
        let (m_lat, m_lon) = south_west.metres_per_degree();
        let (height_m, width_m) = (
            (north_east.lat_deg() - south_west.lat_deg()) * m_lat,
            (north_east.lon_deg() - south_west.lon_deg()) * m_lon,
        );
        let spacing = GRID_SPACING_M.max((height_m * width_m / MAX_GRID_POSTS).sqrt());
        // At least two posts each way, so every point inside has four around it.
        let rows = ((height_m / spacing).ceil() as usize + 1).max(2);
        let cols = ((width_m / spacing).ceil() as usize + 1).max(2);
        let (step_lat, step_lon) = (spacing / m_lat, spacing / m_lon);
        let (north, west) = (north_east.lat_deg(), south_west.lon_deg());
        let mut heights = Vec::with_capacity(rows * cols);
        let (mut lowest, mut highest) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in 0..rows {
            for c in 0..cols {
                let h = LatLon::new(north - r as f64 * step_lat, west + c as f64 * step_lon)
                    .ok()
                    .and_then(|p| dem.height(p))
                    .map(|m| m.0);
                if let Some(h) = h {
                    lowest = lowest.min(h);
                    highest = highest.max(h);
                }
                heights.push(h.map_or(f32::NAN, |h| h as f32));
            }
        }
        if lowest > highest {
            return Err(EngineError::Map(
                "the terrain model has no heights over the map".into(),
            ));
        }
        Ok(Self {
            north,
            west,
            step_lat,
            step_lon,
            cols,
            rows,
            heights,
            lowest,
            highest,
        })
    }

    /// Lowest ground height sampled, metres above mean sea level.
    pub(crate) fn lowest(&self) -> f64 {
        self.lowest
    }

    /// Highest ground height sampled, metres above mean sea level.
    pub(crate) fn highest(&self) -> f64 {
        self.highest
    }

    /// Height at `p`, bilinear between the four posts around it; `None` outside the grid or
    /// next to a post without a height.
    fn height(&self, p: LatLon) -> Option<f64> {
        let u = (p.lon_deg() - self.west) / self.step_lon;
        let v = (self.north - p.lat_deg()) / self.step_lat;
        let (cu, cv) = (self.cols - 1, self.rows - 1);
        if !(u >= 0.0 && v >= 0.0 && u <= cu as f64 && v <= cv as f64) {
            return None;
        }
        let (c0, r0) = ((u as usize).min(cu - 1), (v as usize).min(cv - 1));
        let (fx, fy) = (u - c0 as f64, v - r0 as f64);
        let at = |c: usize, r: usize| f64::from(self.heights[r * self.cols + c]);
        let z = (1.0 - fx) * (1.0 - fy) * at(c0, r0)
            + fx * (1.0 - fy) * at(c0 + 1, r0)
            + (1.0 - fx) * fy * at(c0, r0 + 1)
            + fx * fy * at(c0 + 1, r0 + 1);
        // A void post makes the sum NaN.
        z.is_finite().then_some(z)
    }
}

#[cfg(test)]
mod tests {
    use wildfix_geo::Degrees;

    use super::*;
    use crate::test_support::{heading, slope_height, slope_hgt, write_hgt, SLOPE_MAP_CORNER};

    const CAMERA: Camera = Camera {
        width: 64,
        height: 48,
        hfov_deg: 80.0,
    };

    fn relief(dem: &Dem) -> Relief {
        let (lat, lon) = SLOPE_MAP_CORNER;
        let ll = |lat, lon| LatLon::new(lat, lon).unwrap();
        Relief::sample(
            dem,
            ll(lat - 0.002, lon - 0.004),
            ll(lat + 0.003, lon + 0.008),
        )
        .unwrap()
    }

    fn pixels() -> impl Iterator<Item = PhotoPx> {
        (0..=8).flat_map(|i| {
            (0..=6).map(move |j| PhotoPx {
                x: f64::from(i) * 8.0,
                y: f64::from(j) * 8.0,
            })
        })
    }

    #[test]
    fn rays_end_on_the_terrain_surface() {
        let dem = Dem::open(&slope_hgt("ground-slope")).unwrap();
        let ground = Ground::Relief(relief(&dem));
        let (lat, lon) = SLOPE_MAP_CORNER;
        let nadir = LatLon::new(lat + 0.0005, lon + 0.002).unwrap();
        let eye = Eye {
            nadir,
            ground_msl: slope_height(nadir),
            agl: Metres(60.0),
        };
        let top = eye.ground_msl + 60.0;
        let attitude = Attitude {
            yaw: heading(30.0),
            pitch: Degrees(-80.0),
            roll: Degrees(5.0),
        };
        let (mut shorter, mut longer) = (0, 0);
        for px in pixels() {
            let (g, above) = ground.hit(&CAMERA, px, &attitude, &eye).unwrap();
            let p = nadir.moved_by(g).unwrap();
            assert!(
                (top - above.0 - slope_height(p)).abs() < 0.02,
                "{px:?}: ends {} m above the plane",
                top - above.0 - slope_height(p)
            );
            // On the pixel's own ray: flat ground as far below as the point found.
            let along = CAMERA.pixel_to_ground(px, &attitude, above).unwrap();
            assert!((along.east.0 - g.east.0).abs() + (along.north.0 - g.north.0).abs() < 1e-6);
            // Uphill (east) rays end nearer than over flat ground at the nadir's height.
            shorter += usize::from(above.0 < 59.0);
            longer += usize::from(above.0 > 61.0);
        }
        assert!(
            shorter > 10 && longer > 10,
            "{shorter} shorter, {longer} longer"
        );
    }

    #[test]
    fn level_terrain_is_flat_ground_and_voids_keep_the_last_height() {
        let dem = Dem::open(&write_hgt("ground-level", |r, c| {
            // A void of 3x3 posts east of the centre.
            let void = (r - 600).abs() <= 1 && (c - 601).abs() <= 1;
            (!void).then_some(250)
        }))
        .unwrap();
        let ground = Ground::Relief(relief(&dem));
        let nadir = LatLon::new(60.5, 22.4995).unwrap();
        let eye = Eye {
            nadir,
            ground_msl: 250.0,
            agl: Metres(40.0),
        };
        let attitude = Attitude::nadir(heading(0.0));
        for px in pixels() {
            let (g, above) = ground.hit(&CAMERA, px, &attitude, &eye).unwrap();
            let (flat, same) = Ground::Flat.hit(&CAMERA, px, &attitude, &eye).unwrap();
            assert!((above.0 - same.0).abs() < 1e-9, "{px:?}: {} m", above.0);
            assert!((g.east.0 - flat.east.0).abs() + (g.north.0 - flat.north.0).abs() < 1e-9);
        }
        // Over the void the rays see the plane at its height (the last height found).
        let east = nadir
            .moved_by(EastNorth {
                east: Metres(60.0),
                north: Metres(0.0),
            })
            .unwrap();
        assert_eq!(ground.height(east), None);
        let eye = Eye { nadir: east, ..eye };
        let (_, above) = ground
            .hit(&CAMERA, PhotoPx { x: 32.0, y: 24.0 }, &attitude, &eye)
            .unwrap();
        assert!((above.0 - 40.0).abs() < 1e-9);
    }
}
