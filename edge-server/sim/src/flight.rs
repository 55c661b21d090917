//! Flight planning: where each photo is taken from (independent random poses or one continuous
//! track), with its true attitude and altitude and whether it counts as localizable.

use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use wildfix_engine::camera::{Camera, PhotoPx};
use wildfix_engine::map::Map;
use wildfix_engine::EngineError;
use wildfix_geo::{Attitude, Degrees, EastNorth, Heading, LatLon, Metres};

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

/// One planned photo: true pose and whether it counts as localizable.
pub(crate) struct Shot {
    /// Drone position relative to the map centre.
    pub(crate) pos: EastNorth,
    pub(crate) attitude: Attitude,
    pub(crate) altitude: Metres,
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
        let reach = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .into_iter()
            .filter_map(|(x, y)| widest.pixel_to_ground(PhotoPx { x, y }, &tilted, high))
            .map(|g| g.norm().0)
            .fold(0.0, f64::max);
        Ok(Self {
            map,
            camera,
            min_localizable_share: cfg.min_localizable_share,
            origin,
            south_west: origin.offset_to(corner(south, west)?),
            north_east: origin.offset_to(corner(north, east)?),
            margin: 1.25 * reach,
        })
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
    fn coverage(
        &self,
        camera: &Camera,
        pos: EastNorth,
        attitude: &Attitude,
        altitude: Metres,
    ) -> (bool, f64) {
        let Some(nadir) = self.latlon(pos) else {
            return (false, 0.0);
        };
        let (cols, rows) = COVERAGE_GRID;
        let mut covered = 0;
        for r in 0..rows {
            for c in 0..cols {
                let px = PhotoPx {
                    x: (f64::from(c) + 0.5) / f64::from(cols) * f64::from(camera.width),
                    y: (f64::from(r) + 0.5) / f64::from(rows) * f64::from(camera.height),
                };
                let hit = camera
                    .pixel_to_ground(px, attitude, altitude)
                    .and_then(|g| nadir.moved_by(g).ok())
                    .is_some_and(|p| self.map.covers(p));
                covered += usize::from(hit);
            }
        }
        (
            self.map.covers(nadir),
            covered as f64 / f64::from(cols * rows),
        )
    }

    fn is_localizable(
        &self,
        camera: &Camera,
        pos: EastNorth,
        attitude: &Attitude,
        altitude: Metres,
    ) -> bool {
        let (nadir, share) = self.coverage(camera, pos, attitude, altitude);
        nadir && share >= self.min_localizable_share
    }

    /// A random position meeting `want`; `attitude_at` gives the attitude there, or `None` to
    /// reject the position outright. With `best_effort`, an on-map photo that fits nowhere
    /// within [`BEST_EFFORT_ATTEMPTS`] gets the position with its nadir on imagery and the
    /// most of its footprint covered.
    fn place(
        &self,
        rng: &mut SmallRng,
        want: Want,
        camera: &Camera,
        altitude: Metres,
        best_effort: bool,
        mut attitude_at: impl FnMut(EastNorth) -> Option<Attitude>,
    ) -> Result<(EastNorth, Attitude), EngineError> {
        let m = if want == Want::OffMap {
            self.margin
        } else {
            0.0
        };
        let mut best: Option<(f64, EastNorth, Attitude)> = None;
        for attempt in 0..MAX_PLACEMENT_ATTEMPTS {
            if best_effort && attempt >= BEST_EFFORT_ATTEMPTS {
                if let Some((_, pos, attitude)) = best {
                    return Ok((pos, attitude));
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
            let (nadir, share) = self.coverage(camera, pos, &attitude, altitude);
            let ok = match want {
                Want::OnMap => nadir && share >= MIN_COVERED_ON_MAP,
                Want::OffMap => !nadir && share <= MAX_COVERED_OFF_MAP,
            };
            if ok {
                return Ok((pos, attitude));
            }
            if want == Want::OnMap && nadir && best.as_ref().is_none_or(|b| share > b.0) {
                best = Some((share, pos, attitude));
            }
        }
        Err(EngineError::Map(format!(
            "found no drone position with the point below it {} after {MAX_PLACEMENT_ATTEMPTS} tries; the map's \
             imagery is too small or fragmented for the photo footprint (lower altitude_m or hfov_deg)",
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
                let (pos, attitude) =
                    self.place(&mut rng, want, &camera, altitude, best_effort, |_| {
                        Some(attitude)
                    })?;
                Ok(Shot {
                    pos,
                    attitude,
                    altitude,
                    hfov_deg,
                    localizable: self.is_localizable(&camera, pos, &attitude, altitude),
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
        let waypoint = |rng: &mut SmallRng, from: EastNorth| {
            let want = if rng.random_bool(cfg.out_of_map_fraction) {
                Want::OffMap
            } else {
                Want::OnMap
            };
            self.place(rng, want, &self.camera, nominal, false, |to| {
                (distance(from, to) >= min_leg).then(|| Attitude::nadir(bearing(from, to)))
            })
            .map(|(pos, _)| pos)
        };
        let start_yaw = Heading::from_degrees(rng.random_range(0.0..360.0)).unwrap_or_default();
        let (mut pos, _) =
            self.place(&mut rng, Want::OnMap, &self.camera, nominal, false, |_| {
                Some(Attitude::nadir(start_yaw))
            })?;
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
            let localizable = self.is_localizable(&self.camera(hfov_deg), pos, &attitude, altitude);
            shots.push(Shot {
                pos,
                attitude,
                altitude,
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
            let pos = planner.origin.offset_to(p.position);
            let (nadir, share) =
                planner.coverage(&cfg.camera(), pos, &p.true_attitude(), p.true_altitude);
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
            let pos = planner.origin.offset_to(p.position);
            assert_eq!(
                p.localizable,
                planner.is_localizable(&cfg.camera(), pos, &p.true_attitude(), p.true_altitude)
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
            let pos = planner.origin.offset_to(p.position);
            let (nadir, share) =
                planner.coverage(&cfg.camera(), pos, &p.true_attitude(), p.true_altitude);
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
