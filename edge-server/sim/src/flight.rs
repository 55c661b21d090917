//! Flight planning: where each photo is taken from (independent random poses or one continuous
//! track), with its true attitude and altitude and whether it counts as localizable.
//!
//! Over terrain the drone flies at its altitude above the take-off point (the configured one,
//! or the first photo's ground point), so its height above the ground changes with the ground
//! under it; positions where that height is below [`MIN_AGL_M`] (or the trees' reach) are not
//! chosen, and footprints are those the rays cast on the terrain.

use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use wildfix_engine::camera::{Camera, PhotoPx};
use wildfix_engine::map::Map;
use wildfix_engine::terrain::Dem;
use wildfix_engine::EngineError;
use wildfix_geo::{Attitude, Degrees, EastNorth, Heading, LatLon, Metres};

use crate::ground::{Eye, Ground, Relief};
use crate::{round2, sym, SimConfig};

/// An on-map photo is placed with its nadir on imagery and at least this share of its
/// footprint covered, where its altitude allows.
const MIN_COVERED_ON_MAP: f64 = 0.7;
/// An out-of-map photo has its nadir off imagery and at most this share of its footprint covered.
const MAX_COVERED_OFF_MAP: f64 = 0.2;
/// Photo pixels probed (columns, rows) to estimate how much of a footprint is covered.
const COVERAGE_GRID: (u32, u32) = (9, 7);
/// Random positions tried before giving up on placing one photo.
const MAX_PLACEMENT_ATTEMPTS: usize = 50_000;
/// Positions tried for a photo at a drawn altitude before taking the best one found: a high
/// photo's footprint may not fit on the imagery anywhere.
const BEST_EFFORT_ATTEMPTS: usize = 3_000;
/// Lowest height above the terrain a drone is placed at, metres.
const MIN_AGL_M: f64 = 10.0;
/// The terrain is sampled this many flat footprint reaches (at the highest altitude) around
/// the map: off-map positions and their footprints lie within it.
const RELIEF_PAD_REACHES: f64 = 3.0;

/// One planned photo: true pose and whether it counts as localizable.
pub(crate) struct Shot {
    pub(crate) attitude: Attitude,
    /// Above the take-off point over terrain, else above the (flat) ground.
    pub(crate) altitude: Metres,
    /// The camera: the point below it, the ground's height there and its height above it.
    pub(crate) eye: Eye,
    /// True horizontal field of view, degrees.
    pub(crate) hfov_deg: f64,
    pub(crate) localizable: bool,
}

/// Where a placement must put the photo.
#[derive(Clone, Copy, PartialEq)]
enum Want {
    OnMap,
    OffMap,
}

/// Chooses drone positions on the local plane around the map centre.
pub(crate) struct Planner<'a> {
    map: &'a Map,
    /// Where the rays land.
    ground: Ground,
    /// Ground height of the configured take-off point above mean sea level.
    takeoff_msl: Option<f64>,
    /// Lowest height above the terrain a drone may fly at.
    min_agl: f64,
    /// The camera at `hfov_deg`; each shot's has its own field of view.
    camera: Camera,
    min_localizable_share: f64,
    origin: LatLon,
    /// South-west and north-east corners of the map's bounding box.
    south_west: EastNorth,
    north_east: EastNorth,
    /// How far beyond the bounding box off-map positions may lie: just far enough that a
    /// whole footprint fits outside, so tracks leaving the map come back soon.
    margin: f64,
}

impl<'a> Planner<'a> {
    pub(crate) fn new(map: &'a Map, cfg: &SimConfig) -> Result<Self, EngineError> {
        let (nw, se) = map.bounds();
        let (north, west, south, east) = (nw.lat_deg(), nw.lon_deg(), se.lat_deg(), se.lon_deg());
        let corner = |lat, lon| LatLon::new(lat, lon).map_err(|e| EngineError::Map(e.to_string()));
        let origin = corner((north + south) / 2.0, (west + east) / 2.0)?;
        let camera = cfg.camera();
        let tilted = Attitude {
            yaw: Heading::default(),
            pitch: Degrees(-90.0 + cfg.pitch_jitter_deg),
            roll: Degrees(cfg.roll_jitter_deg),
        };
        // The jitter scales with the nominal altitude (written so that it is exact for a fixed
        // one: the default set's placement must not move by a rounding).
        let highest = cfg.highest_nominal_m();
        let high = Metres(highest + cfg.altitude_jitter_m * (highest / cfg.altitude_m));
        let widest = Camera {
            hfov_deg: cfg.widest_hfov_deg(),
            ..camera
        };
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        let reach = |high: Metres| {
            [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
                .into_iter()
                .filter_map(|(x, y)| widest.pixel_to_ground(PhotoPx { x, y }, &tilted, high))
                .map(|g| g.norm().0)
                .fold(0.0, f64::max)
        };
        let mut reach_m = reach(high);
        let (mut ground, mut takeoff_msl) = (Ground::Flat, None);
        if let Some(terrain) = &cfg.terrain {
            let dem = Dem::open(&terrain.dem)?;
            let pad = RELIEF_PAD_REACHES * reach_m;
            let (m_lat, m_lon) = origin.metres_per_degree();
            let relief = Relief::sample(
                &dem,
                corner(south - pad / m_lat, west - pad / m_lon)?,
                corner(north + pad / m_lat, east + pad / m_lon)?,
            )?;
            let (lowest, highest) = (relief.lowest(), relief.highest());
            if let Some(at) = terrain.takeoff {
                takeoff_msl = Some(dem.height(at).map(|m| m.0).ok_or_else(|| {
                    EngineError::Invalid(format!(
                        "the take-off point {:.6}, {:.6} is off the terrain model {}",
                        at.lat_deg(),
                        at.lon_deg(),
                        terrain.dem.display()
                    ))
                })?);
            }
            // Over ground lower than the take-off the drone is higher above it.
            reach_m = reach(Metres(high.0 + (highest - lowest)));
            ground = Ground::Relief(relief);
        }
        Ok(Self {
            map,
            ground,
            takeoff_msl,
            min_agl: MIN_AGL_M.max(cfg.canopy_height_m / 0.6),
            camera,
            min_localizable_share: cfg.min_localizable_share,
            origin,
            south_west: origin.offset_to(corner(south, west)?),
            north_east: origin.offset_to(corner(north, east)?),
            margin: 1.25 * reach_m,
        })
    }

    /// Where the rays land.
    pub(crate) fn ground(&self) -> &Ground {
        &self.ground
    }

    /// The camera above `pos` at `altitude` (above the take-off, `takeoff_msl`; `None`: this
    /// photo is taken above the take-off point); `None` off the globe, or over terrain where
    /// the drone would be lower than `min_agl` above the ground, or where neither the ground
    /// nor the take-off has a height. Ground without a height (a void in the model) is taken
    /// at the take-off's height.
    fn eye(&self, pos: EastNorth, altitude: Metres, takeoff_msl: Option<f64>) -> Option<Eye> {
        let nadir = self.latlon(pos)?;
        if matches!(self.ground, Ground::Flat) {
            return Some(Eye::flat(nadir, altitude));
        }
        let (ground_msl, agl) = match (self.ground.height(nadir), takeoff_msl) {
            (Some(g), Some(t)) => (g, t + altitude.0 - g),
            (Some(g), None) => (g, altitude.0),
            (None, Some(t)) => (t, altitude.0),
            (None, None) => return None,
        };
        (agl >= self.min_agl).then(|| Eye {
            nadir,
            ground_msl,
            agl: Metres(round2(agl)),
        })
    }

    /// The take-off height once the first photo is placed: the configured one, or the ground
    /// under the first photo (on flat ground there is none).
    fn takeoff_after(&self, takeoff_msl: Option<f64>, first: &Eye) -> Option<f64> {
        match self.ground {
            Ground::Flat => None,
            Ground::Relief(_) => takeoff_msl.or(Some(first.ground_msl)),
        }
    }

    pub(crate) fn latlon(&self, p: EastNorth) -> Option<LatLon> {
        self.origin.moved_by(p).ok()
    }

    /// The camera of a photo with field of view `hfov_deg`.
    fn camera(&self, hfov_deg: f64) -> Camera {
        Camera {
            hfov_deg,
            ..self.camera
        }
    }

    /// Whether the point below the drone is on imagery, and the covered share of the footprint.
    fn coverage(&self, camera: &Camera, eye: &Eye, attitude: &Attitude) -> (bool, f64) {
        let nadir = eye.nadir;
        let (cols, rows) = COVERAGE_GRID;
        let mut covered = 0;
        for r in 0..rows {
            for c in 0..cols {
                let px = PhotoPx {
                    x: (f64::from(c) + 0.5) / f64::from(cols) * f64::from(camera.width),
                    y: (f64::from(r) + 0.5) / f64::from(rows) * f64::from(camera.height),
                };
                let hit = self
                    .ground
                    .hit(camera, px, attitude, eye)
                    .and_then(|(g, _)| nadir.moved_by(g).ok())
                    .is_some_and(|p| self.map.covers(p));
                covered += usize::from(hit);
            }
        }
        (
            self.map.covers(nadir),
            covered as f64 / f64::from(cols * rows),
        )
    }

    fn is_localizable(&self, camera: &Camera, eye: &Eye, attitude: &Attitude) -> bool {
        let (nadir, share) = self.coverage(camera, eye, attitude);
        nadir && share >= self.min_localizable_share
    }

    /// A random position meeting `want` at `altitude` (above `takeoff_msl` over terrain, see
    /// [`Planner::eye`]); `attitude_at` gives the attitude there, or `None` to reject the
    /// position outright. With `best_effort`, an on-map photo that fits nowhere within
    /// [`BEST_EFFORT_ATTEMPTS`] gets the position with its nadir on imagery and the most of its
    /// footprint covered.
    #[allow(clippy::too_many_arguments)]
    fn place(
        &self,
        rng: &mut SmallRng,
        want: Want,
        camera: &Camera,
        altitude: Metres,
        takeoff_msl: Option<f64>,
        best_effort: bool,
        mut attitude_at: impl FnMut(EastNorth) -> Option<Attitude>,
    ) -> Result<(EastNorth, Attitude, Eye), EngineError> {
        let m = if want == Want::OffMap {
            self.margin
        } else {
            0.0
        };
        let mut best: Option<(f64, EastNorth, Attitude, Eye)> = None;
        for attempt in 0..MAX_PLACEMENT_ATTEMPTS {
            if best_effort && attempt >= BEST_EFFORT_ATTEMPTS {
                if let Some((_, pos, attitude, eye)) = best {
                    return Ok((pos, attitude, eye));
                }
            }
            let pos = EastNorth {
                east: Metres(
                    rng.random_range(self.south_west.east.0 - m..=self.north_east.east.0 + m),
                ),
                north: Metres(
                    rng.random_range(self.south_west.north.0 - m..=self.north_east.north.0 + m),
                ),
            };
            let Some(attitude) = attitude_at(pos) else {
                continue;
            };
            let Some(eye) = self.eye(pos, altitude, takeoff_msl) else {
                continue;
            };
            let (nadir, share) = self.coverage(camera, &eye, &attitude);
            let ok = match want {
                Want::OnMap => nadir && share >= MIN_COVERED_ON_MAP,
                Want::OffMap => !nadir && share <= MAX_COVERED_OFF_MAP,
            };
            if ok {
                return Ok((pos, attitude, eye));
            }
            if want == Want::OnMap && nadir && best.as_ref().is_none_or(|b| share > b.0) {
                best = Some((share, pos, attitude, eye));
            }
        }
        Err(EngineError::Map(format!(
            "found no drone position with the point below it {} after {MAX_PLACEMENT_ATTEMPTS} tries; the map's \
             imagery is too small or fragmented for the photo footprint (lower altitude_m or hfov_deg), or \
             the terrain rises too close to the drone (raise altitude_m)",
            match want {
                Want::OnMap => "on imagery and 70% of the footprint covered",
                Want::OffMap => "off imagery and at most 20% of the footprint covered",
            }
        )))
    }

    /// True attitude around `yaw_deg`, with gimbal jitter, at the metadata's precision.
    fn attitude(rng: &mut SmallRng, cfg: &SimConfig, yaw_deg: f64) -> Attitude {
        Attitude {
            yaw: Heading::from_degrees(round2(yaw_deg)).unwrap_or_default(),
            pitch: Degrees(round2(-90.0 + sym(rng, cfg.pitch_jitter_deg))),
            roll: Degrees(round2(sym(rng, cfg.roll_jitter_deg))),
        }
    }

    /// A photo's true field of view: `hfov_deg`, or drawn from `hfov_range_deg`.
    fn hfov(rng: &mut SmallRng, cfg: &SimConfig) -> f64 {
        cfg.hfov_range_deg
            .map_or(cfg.hfov_deg, |(lo, hi)| round2(rng.random_range(lo..=hi)))
    }

    /// Independent photos: random heading and position; the out-of-map share chosen exactly.
    pub(crate) fn independent(&self, cfg: &SimConfig) -> Result<Vec<Shot>, EngineError> {
        let mut rng = SmallRng::seed_from_u64(cfg.seed);
        let off_count = (cfg.count as f64 * cfg.out_of_map_fraction).round() as usize;
        let mut off_map: Vec<bool> = (0..cfg.count).map(|i| i < off_count).collect();
        off_map.shuffle(&mut rng);
        let mut takeoff_msl = self.takeoff_msl;
        off_map
            .into_iter()
            .map(|off| {
                let yaw = rng.random_range(0.0..360.0);
                let attitude = Self::attitude(&mut rng, cfg, yaw);
                // Log-uniform: as many photos per doubling of height. No draw without a range,
                // so the default set stays as it was.
                let nominal = cfg.altitude_range_m.map_or(cfg.altitude_m, |(lo, hi)| {
                    rng.random_range(lo.ln()..=hi.ln()).exp()
                });
                let jitter = cfg.altitude_jitter_m * nominal / cfg.altitude_m;
                let altitude = Metres(round2(nominal + sym(&mut rng, jitter)));
                let hfov_deg = Self::hfov(&mut rng, cfg);
                let camera = self.camera(hfov_deg);
                let want = if off { Want::OffMap } else { Want::OnMap };
                let best_effort = cfg.altitude_range_m.is_some();
                let (_, attitude, eye) = self.place(
                    &mut rng,
                    want,
                    &camera,
                    altitude,
                    takeoff_msl,
                    best_effort,
                    |_| Some(attitude),
                )?;
                takeoff_msl = self.takeoff_after(takeoff_msl, &eye);
                Ok(Shot {
                    attitude,
                    altitude,
                    eye,
                    hfov_deg,
                    localizable: self.is_localizable(&camera, &eye, &attitude),
                })
            })
            .collect()
    }

    /// One continuous flight: straight legs at `speed_mps` between random waypoints, the camera
    /// facing the direction of travel. Each photo is localizable when its own footprint is.
    pub(crate) fn track(&self, cfg: &SimConfig) -> Result<Vec<Shot>, EngineError> {
        let mut rng = SmallRng::seed_from_u64(cfg.seed);
        let step = cfg.speed_mps * cfg.interval_s;
        // Legs longer than two steps: every leg gets at least one photo.
        let min_leg = 2.0 * step;
        let nominal = Metres(cfg.altitude_m);
        let start_yaw = Heading::from_degrees(rng.random_range(0.0..360.0)).unwrap_or_default();
        let (mut pos, _, start) = self.place(
            &mut rng,
            Want::OnMap,
            &self.camera,
            nominal,
            self.takeoff_msl,
            false,
            |_| Some(Attitude::nadir(start_yaw)),
        )?;
        // The flight starts above its take-off point unless one is configured.
        let takeoff_msl = self.takeoff_after(self.takeoff_msl, &start);
        let waypoint = |rng: &mut SmallRng, from: EastNorth| {
            let want = if rng.random_bool(cfg.out_of_map_fraction) {
                Want::OffMap
            } else {
                Want::OnMap
            };
            self.place(rng, want, &self.camera, nominal, takeoff_msl, false, |to| {
                (distance(from, to) >= min_leg).then(|| Attitude::nadir(bearing(from, to)))
            })
            .map(|(pos, _, _)| pos)
        };
        let mut target = waypoint(&mut rng, pos)?;
        let mut altitude_offset = 0.0;
        let mut shots = Vec::with_capacity(cfg.count);
        for i in 0..cfg.count {
            if i > 0 {
                let mut left = step;
                loop {
                    let d = distance(pos, target);
                    if d > left {
                        let f = left / d;
                        pos = EastNorth {
                            east: Metres(pos.east.0 + (target.east.0 - pos.east.0) * f),
                            north: Metres(pos.north.0 + (target.north.0 - pos.north.0) * f),
                        };
                        break;
                    }
                    left -= d;
                    pos = target;
                    target = waypoint(&mut rng, pos)?;
                }
            }
            let attitude = Self::attitude(&mut rng, cfg, bearing(pos, target).degrees());
            // Altitude drifts rather than jumps between consecutive photos.
            let j = cfg.altitude_jitter_m;
            altitude_offset = (altitude_offset + sym(&mut rng, j / 4.0)).clamp(-j, j);
            let altitude = Metres(round2(cfg.altitude_m + altitude_offset));
            let hfov_deg = Self::hfov(&mut rng, cfg);
            // Waypoints are high enough above the terrain, the ground between them may not be.
            let eye = match self.eye(pos, altitude, takeoff_msl) {
                Some(eye) => eye,
                None if self.latlon(pos).is_none() => return Err(crate::off_globe(pos)),
                None => {
                    return Err(EngineError::Map(format!(
                        "photo {i} of the track: the terrain rises within {:.0} m of the drone, \
                         or the model has no height there (raise altitude_m)",
                        self.min_agl
                    )))
                }
            };
            let localizable = self.is_localizable(&self.camera(hfov_deg), &eye, &attitude);
            shots.push(Shot {
                attitude,
                altitude,
                eye,
                hfov_deg,
                localizable,
            });
        }
        Ok(shots)
    }
}

fn distance(a: EastNorth, b: EastNorth) -> f64 {
    (b.east.0 - a.east.0).hypot(b.north.0 - a.north.0)
}

/// Heading of travel from `a` to `b`, clockwise from north.
fn bearing(a: EastNorth, b: EastNorth) -> Heading {
    let deg = (b.east.0 - a.east.0)
        .atan2(b.north.0 - a.north.0)
        .to_degrees();
    Heading::from_degrees(deg).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate;
    use crate::test_support::{heading, small_config, synthetic_map, tmpdir};

    #[test]
    fn off_map_photos_are_uncovered_and_textured() {
        let map = synthetic_map("offmap");
        let cfg = small_config();
        let dir = tmpdir("offmap-out");
        let photos = simulate(&map, &cfg, &dir, |_| {}).unwrap();
        let planner = Planner::new(&map, &cfg).unwrap();
        assert_eq!(photos.iter().filter(|p| !p.localizable).count(), 4);
        for p in &photos {
            let eye = Eye::flat(p.position, p.true_altitude);
            let (nadir, share) = planner.coverage(&cfg.camera(), &eye, &p.true_attitude());
            assert_eq!(nadir, map.covers(p.position));
            if p.localizable {
                assert!(nadir && share >= 0.7, "{p:?}: {share}");
            } else {
                assert!(!nadir && share <= 0.2, "{p:?}: {share}");
                // Unknown terrain, not black.
                let img = image::open(dir.join(&p.file)).unwrap().to_luma8();
                let n = img.as_raw().len() as f64;
                let mean = img.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / n;
                let var = img
                    .as_raw()
                    .iter()
                    .map(|&v| (f64::from(v) - mean).powi(2))
                    .sum::<f64>()
                    / n;
                assert!(
                    mean > 25.0 && var.sqrt() > 3.0,
                    "{}: mean {mean} sd {}",
                    p.file,
                    var.sqrt()
                );
            }
        }
    }

    #[test]
    fn track_is_continuous_and_faces_the_direction_of_travel() {
        let map = synthetic_map("track");
        let cfg = SimConfig {
            count: 40,
            track: true,
            speed_mps: 5.0,
            interval_s: 1.0,
            out_of_map_fraction: 0.2,
            ..small_config()
        };
        let photos = simulate(&map, &cfg, &tmpdir("track-out"), |_| {}).unwrap();
        assert_eq!(photos.len(), 40);
        let mut facing = 0;
        for (i, pair) in photos.windows(2).enumerate() {
            let (a, b) = (&pair[0], &pair[1]);
            let step = a.position.haversine(b.position).0;
            assert!(step <= 5.0 + 1e-3 && step > 0.1, "step {step}");
            assert!(
                ((b.timestamp_s - a.timestamp_s) - 1.0).abs() < 1e-9
                    && (a.timestamp_s - i as f64).abs() < 1e-9
            );
            let off = a.position.offset_to(b.position);
            let travel = heading(off.east.0.atan2(off.north.0).to_degrees());
            facing += usize::from(travel.difference(a.true_yaw).abs() < 1.0);
        }
        // Only photos just before a waypoint turn look elsewhere.
        assert!(facing >= 30, "{facing} of 39 face the direction of travel");
        let planner = Planner::new(&map, &cfg).unwrap();
        for p in &photos {
            let eye = Eye::flat(p.position, p.true_altitude);
            assert_eq!(
                p.localizable,
                planner.is_localizable(&cfg.camera(), &eye, &p.true_attitude())
            );
        }
    }

    #[test]
    fn drawn_altitudes_span_the_range_and_high_photos_are_localizable_only_if_covered() {
        let map = synthetic_map("alt-range");
        let cfg = SimConfig {
            count: 24,
            altitude_range_m: Some((20.0, 400.0)),
            min_localizable_share: 0.4,
            out_of_map_fraction: 0.0,
            ..small_config()
        };
        let photos = simulate(&map, &cfg, &tmpdir("alt-range-out"), |_| {}).unwrap();
        let planner = Planner::new(&map, &cfg).unwrap();
        let jitter = cfg.altitude_jitter_m / cfg.altitude_m;
        for p in &photos {
            let alt = p.true_altitude.0;
            assert!(alt >= 20.0 * (1.0 - jitter) - 0.01 && alt <= 400.0 * (1.0 + jitter) + 0.01);
            let eye = Eye::flat(p.position, p.true_altitude);
            let (nadir, share) = planner.coverage(&cfg.camera(), &eye, &p.true_attitude());
            assert!(nadir, "on-map photos keep their nadir on imagery");
            assert_eq!(p.localizable, share >= 0.4, "{alt} m: {share}");
        }
        let low = photos.iter().filter(|p| p.true_altitude.0 < 60.0).count();
        let high: Vec<_> = photos
            .iter()
            .filter(|p| p.true_altitude.0 > 150.0)
            .collect();
        assert!(low > 0 && !high.is_empty());
        // A 400 m photo's footprint (460 x 350 m) is mostly off a 222 x 111 m map.
        assert!(high.iter().any(|p| !p.localizable));
    }
}
