//! Simulated drone photos with ground truth, rendered from the map, for accuracy tests and
//! benchmarks.
//!
//! Every pixel's ray (true attitude, altitude and field of view) is cast onto flat ground with
//! [`Camera::pixel_to_ground`](wildfix_engine::camera::Camera::pixel_to_ground), or onto the
//! surface of a terrain model ([`SimConfig::terrain`]), and the map mosaic is sampled there,
//! or on the tree canopy it meets first (relief displacement). The
//! look is then changed the way a real photo differs from satellite imagery of another season
//! and time (season shift of the vegetation, cloud shadows, haze, thin clouds, brightness,
//! contrast, gamma, saturation, colour cast, optical blur, sensor noise, JPEG), and the metadata
//! is written with the errors a real drone reports (compass bias and noise, altitude error, a
//! field of view left out) next to the truth and the conditions each photo had. One seed
//! reproduces a whole set byte for byte. [`SimConfig::default`] is the easy set,
//! [`SimConfig::hard`] the hard one (issue 9).
//!
//! One module per job: `config` (what to simulate, [`SimConfig`]), `flight` (where each photo
//! is taken from), `ground` (where a ray meets flat ground or the terrain), `render` (the view
//! of the map from there, with `terrain` off the imagery and `canopy` heights for parallax), `appearance` (the photometric changes and weather),
//! `metadata` (the [`METADATA_FILE`] rows); this file ties them together in [`simulate`].
//! [`mirror`] writes larger maps (the map and mirrored copies) for the map-scale benchmark.

#![warn(missing_docs)]

mod appearance;
mod canopy;
mod config;
mod flight;
mod ground;
mod metadata;
pub mod mirror;
mod render;
mod terrain;
#[cfg(test)]
mod test_support;

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use image::codecs::jpeg::JpegEncoder;
use image::RgbImage;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use wildfix_engine::camera::{Camera, PhotoPx};
use wildfix_engine::map::Map;
use wildfix_engine::EngineError;
use wildfix_geo::{Attitude, Degrees, EastNorth, Heading, LatLon, Metres};

use crate::appearance::Look;
use crate::canopy::Canopy;
pub use crate::config::{Condition, Preset, SimConfig, SimTerrain};
use crate::flight::Planner;
pub use crate::metadata::TRUTH_COLUMNS;
use crate::render::render_view;
pub use wildfix_dataset::METADATA_FILE;

/// The conditions a photo was rendered with (truth columns `Haze`, `Cloud`, `Season`,
/// `Canopy_Parallax`); 0 where it had none.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Conditions {
    /// Haze's air light share at the nadir.
    pub haze: f64,
    /// Share of the photo under thin cloud.
    pub cloud: f64,
    /// Season shift strength.
    pub season: f64,
    /// Tallest trees over the true altitude: the share of its distance from the nadir by which
    /// the tallest canopy is displaced.
    pub canopy_parallax: f64,
}

/// One simulated photo: what its metadata reports and the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimPhoto {
    /// File name inside the output folder (`sim_0000.jpg`, ...).
    pub file: String,
    /// True drone position (the `Latitude`/`Longitude` columns).
    pub position: LatLon,
    /// Altitude as reported, with its error (`Altitude`): above the take-off point over
    /// terrain, else above the ground.
    pub reported_altitude: Metres,
    /// True gimbal roll in degrees (`Gimball_Roll`).
    pub gimbal_roll_deg: f64,
    /// Camera heading as reported, with compass bias and noise (`Gimball_Yaw`, `Flight_Yaw`).
    pub reported_yaw: Heading,
    /// True gimbal pitch in degrees, -90 = nadir (`Gimball_Pitch`).
    pub gimbal_pitch_deg: f64,
    /// True horizontal field of view in degrees (`True_Hfov_Deg`, and `Hfov_Deg` when
    /// reported).
    pub hfov_deg: f64,
    /// Whether the field of view is in the metadata the engine reads.
    pub hfov_reported: bool,
    /// True camera heading (`True_Yaw`).
    pub true_yaw: Heading,
    /// True altitude, from what `Altitude` is measured from (`True_Altitude`): the take-off
    /// point over terrain, else the ground.
    pub true_altitude: Metres,
    /// True height above the ground below the drone (`True_AGL`); the true altitude on flat
    /// ground.
    pub true_agl: Metres,
    /// Whether the photo is over imagery and should be localized (`Localizable`).
    pub localizable: bool,
    /// Capture time in seconds from the first photo (`Timestamp_s`).
    pub timestamp_s: f64,
    /// The hard conditions it was rendered with.
    pub conditions: Conditions,
}

impl SimPhoto {
    /// The attitude the photo was really taken with.
    pub fn true_attitude(&self) -> Attitude {
        Attitude {
            yaw: self.true_yaw,
            pitch: Degrees(self.gimbal_pitch_deg),
            roll: Degrees(self.gimbal_roll_deg),
        }
    }
}

/// Renders `cfg.count` photos of `map` into `out_dir` (created if missing) as `sim_XXXX.jpg`
/// plus [`METADATA_FILE`], calling `progress` with the number of photos done so far.
pub fn simulate(
    map: &Map,
    cfg: &SimConfig,
    out_dir: &Path,
    mut progress: impl FnMut(usize),
) -> Result<Vec<SimPhoto>, EngineError> {
    cfg.validate()?;
    let planner = Planner::new(map, cfg)?;
    let shots = if cfg.track {
        planner.track(cfg)?
    } else {
        planner.independent(cfg)?
    };
    let mosaic = map.mosaic(Metres(cfg.render_gsd_m), |_| {})?;
    let canopy = (cfg.canopy_height_m > 0.0).then(|| Canopy::new(&mosaic, cfg.canopy_height_m));
    std::fs::create_dir_all(out_dir).map_err(|e| EngineError::io(out_dir, e))?;
    let mut photos = Vec::with_capacity(shots.len());
    for (i, shot) in shots.iter().enumerate() {
        // A generator per photo keeps its look independent of how placement consumed randomness.
        let mut rng =
            SmallRng::seed_from_u64(cfg.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (eye, position) = (&shot.eye, shot.eye.nadir);
        let camera = Camera {
            hfov_deg: shot.hfov_deg,
            ..cfg.camera()
        };
        let view = render_view(
            &mosaic,
            canopy.as_ref(),
            planner.ground(),
            &camera,
            &shot.attitude,
            eye,
        );
        let look = Look::draw(&mut rng, cfg);
        // Haze by the line of sight as over flat ground at the nadir's height: it is a look.
        let slant = |x: u32, y: u32| slant_ratio(&camera, &shot.attitude, eye.agl, x, y);
        let image = look.apply(&view, cfg.noise_sigma, slant, &mut rng);
        let reported = shot.attitude.yaw.degrees()
            + cfg.heading_bias_deg
            + sym(&mut rng, cfg.heading_noise_deg);
        let reported_yaw = Heading::from_degrees(round2(reported)).ok_or_else(|| {
            EngineError::Invalid(format!("reported heading is not finite: {reported}"))
        })?;
        let reported_altitude = Metres(round2(
            shot.altitude.0 * (1.0 + sym(&mut rng, cfg.altitude_error_frac)),
        ));
        let file = format!("sim_{i:04}.jpg");
        write_jpeg(&out_dir.join(&file), &image, look.quality)?;
        photos.push(SimPhoto {
            file,
            position,
            reported_altitude,
            gimbal_roll_deg: shot.attitude.roll.0,
            reported_yaw,
            gimbal_pitch_deg: shot.attitude.pitch.0,
            hfov_deg: shot.hfov_deg,
            hfov_reported: cfg.report_hfov,
            true_yaw: shot.attitude.yaw,
            true_altitude: shot.altitude,
            true_agl: eye.agl,
            localizable: shot.localizable,
            timestamp_s: i as f64 * cfg.interval_s,
            conditions: Conditions {
                canopy_parallax: round2(cfg.canopy_height_m / eye.agl.0),
                ..look.conditions()
            },
        });
        progress(i + 1);
    }
    metadata::write_metadata(out_dir, &photos)?;
    Ok(photos)
}

/// Length of the line of sight through photo pixel (`x`, `y`) over the altitude; long where
/// it misses the ground.
fn slant_ratio(camera: &Camera, attitude: &Attitude, altitude: Metres, x: u32, y: u32) -> f32 {
    let px = PhotoPx {
        x: f64::from(x) + 0.5,
        y: f64::from(y) + 0.5,
    };
    camera
        .pixel_to_ground(px, attitude, altitude)
        .map_or(MAX_SLANT, |g| {
            (g.norm().0.hypot(altitude.0) / altitude.0).min(f64::from(MAX_SLANT)) as f32
        })
}

/// Longest line of sight [`slant_ratio`] gives, over the altitude (rays near or above the horizon).
const MAX_SLANT: f32 = 6.0;

/// Uniform in `[-a, a]` (`a >= 0`).
pub(crate) fn sym(rng: &mut SmallRng, a: f64) -> f64 {
    rng.random_range(-a..=a)
}

/// Rounds to the metadata's two decimals, so the truth written equals the truth rendered.
pub(crate) fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}

fn write_jpeg(path: &Path, image: &RgbImage, quality: u8) -> Result<(), EngineError> {
    let file = File::create(path).map_err(|e| EngineError::io(path, e))?;
    let mut writer = BufWriter::new(file);
    JpegEncoder::new_with_quality(&mut writer, quality)
        .encode_image(image)
        .map_err(|e| EngineError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    std::io::Write::flush(&mut writer).map_err(|e| EngineError::io(path, e))
}

pub(crate) fn off_globe(p: EastNorth) -> EngineError {
    EngineError::Map(format!(
        "simulated position {:.0} m east, {:.0} m north of the map centre is not a valid lat/lon",
        p.east.0, p.north.0
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{
        slope_height, slope_hgt, small_config, synthetic_map, synthetic_map_on_slope, tmpdir,
        write_hgt,
    };

    #[test]
    fn same_seed_same_output() {
        let map = synthetic_map("seed");
        let cfg = SimConfig {
            count: 4,
            ..small_config()
        };
        let run = |seed: u64, name: &str| {
            let dir = tmpdir(name);
            simulate(
                &map,
                &SimConfig {
                    seed,
                    ..cfg.clone()
                },
                &dir,
                |_| {},
            )
            .unwrap();
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
                .unwrap()
                .map(|e| e.unwrap().path())
                .map(|p| {
                    (
                        p.file_name().unwrap().to_string_lossy().into_owned(),
                        std::fs::read(&p).unwrap(),
                    )
                })
                .collect();
            files.sort();
            files
        };
        let a = run(7, "seed-a");
        assert_eq!(a.len(), 5);
        assert_eq!(a, run(7, "seed-b"));
        assert_ne!(a, run(8, "seed-c"));
    }

    #[test]
    fn rejects_bad_config() {
        let map = synthetic_map("invalid");
        let dir = tmpdir("invalid-out");
        for bad in [
            SimConfig {
                count: 0,
                ..small_config()
            },
            SimConfig {
                width: 0,
                ..small_config()
            },
            SimConfig {
                hfov_deg: 5.0,
                ..small_config()
            },
            SimConfig {
                hfov_deg: 170.0,
                ..small_config()
            },
            SimConfig {
                altitude_m: -1.0,
                ..small_config()
            },
            SimConfig {
                altitude_m: f64::NAN,
                ..small_config()
            },
            SimConfig {
                jpeg_quality: (90, 80),
                ..small_config()
            },
            SimConfig {
                blur_sigma_px: (0.0, f64::INFINITY),
                ..small_config()
            },
            SimConfig {
                out_of_map_fraction: 1.5,
                ..small_config()
            },
            SimConfig {
                hfov_range_deg: Some((70.0, 60.0)),
                ..small_config()
            },
            SimConfig {
                altitude_range_m: Some((50.0, 100.0)),
                track: true,
                ..small_config()
            },
            SimConfig {
                haze: Condition {
                    chance: 1.5,
                    max: 0.2,
                },
                ..small_config()
            },
            SimConfig {
                canopy_height_m: 30.0,
                ..small_config()
            },
            SimConfig {
                min_localizable_share: 0.1,
                ..small_config()
            },
        ] {
            let err = simulate(&map, &bad, &dir, |_| {}).unwrap_err();
            assert!(matches!(err, EngineError::Invalid(_)), "{err}");
        }
        // A footprint far larger than the imagery cannot be placed: an error, not a hang.
        let err = simulate(
            &map,
            &SimConfig {
                altitude_m: 2000.0,
                ..small_config()
            },
            &dir,
            |_| {},
        )
        .unwrap_err();
        assert!(matches!(err, EngineError::Map(_)), "{err}");
        assert!(SimConfig::default().validate().is_ok());
    }

    #[test]
    fn hard_preset_validates_reproduces_and_records_its_conditions() {
        assert!(SimConfig::hard().validate().is_ok());
        let map = synthetic_map("hard");
        // The hard set, small: photos and altitudes scaled to the two-tile map.
        let cfg = SimConfig {
            count: 16,
            width: 64,
            height: 48,
            render_gsd_m: 0.5,
            altitude_range_m: Some((30.0, 150.0)),
            canopy_height_m: 15.0,
            ..SimConfig::hard()
        };
        let run = |name: &str| {
            let dir = tmpdir(name);
            let photos = simulate(&map, &cfg, &dir, |_| {}).unwrap();
            let bytes: Vec<Vec<u8>> = photos
                .iter()
                .map(|p| std::fs::read(dir.join(&p.file)).unwrap())
                .collect();
            (
                photos,
                bytes,
                std::fs::read(dir.join(METADATA_FILE)).unwrap(),
            )
        };
        let (photos, images, csv) = run("hard-a");
        assert_eq!((images, csv), {
            let (_, images, csv) = run("hard-b");
            (images, csv)
        });
        let c: Vec<Conditions> = photos.iter().map(|p| p.conditions).collect();
        for (name, strength) in [
            (
                "haze",
                &(|c: &Conditions| c.haze) as &dyn Fn(&Conditions) -> f64,
            ),
            ("cloud", &|c| c.cloud),
            ("season", &|c| c.season),
        ] {
            let with = c.iter().filter(|c| strength(c) > 0.0).count();
            assert!(with > 0 && with < c.len(), "{name}: {with} of {}", c.len());
        }
        for p in &photos {
            assert!(!p.hfov_reported && (65.0..=84.0).contains(&p.hfov_deg));
            assert!((p.conditions.canopy_parallax - 15.0 / p.true_altitude.0).abs() < 0.01);
            let tilt = (p.gimbal_pitch_deg + 90.0)
                .abs()
                .max(p.gimbal_roll_deg.abs());
            assert!(tilt <= 15.0);
        }
        assert!(photos
            .iter()
            .any(|p| (p.gimbal_pitch_deg + 90.0).abs() > 8.0));
    }

    #[test]
    fn over_terrain_altitudes_are_above_the_take_off_and_the_truth_has_the_height_above_ground() {
        let dem = slope_hgt("sim-slope-dem");
        let map = synthetic_map_on_slope("sim-slope");
        let cfg = SimConfig {
            count: 12,
            out_of_map_fraction: 0.25,
            terrain: Some(SimTerrain {
                dem: dem.clone(),
                takeoff: None,
            }),
            ..small_config()
        };
        let dir = tmpdir("sim-slope-out");
        let photos = simulate(&map, &cfg, &dir, |_| {}).unwrap();
        // Taken off below the first photo.
        let takeoff = slope_height(photos[0].position);
        assert_eq!(photos[0].true_agl, photos[0].true_altitude);
        let rows = wildfix_dataset::read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
        let mut reader = csv::Reader::from_path(dir.join(METADATA_FILE)).unwrap();
        let agl_col = reader
            .headers()
            .unwrap()
            .iter()
            .position(|h| h == "True_AGL")
            .unwrap();
        let truth_agl: Vec<f64> = reader
            .records()
            .map(|r| r.unwrap()[agl_col].parse().unwrap())
            .collect();
        let mut relief_shows = 0;
        for ((p, row), written) in photos.iter().zip(&rows).zip(truth_agl) {
            let agl = takeoff + p.true_altitude.0 - slope_height(p.position);
            assert!((p.true_agl.0 - agl).abs() < 0.01, "{p:?}: {agl} m");
            assert!((written - p.true_agl.0).abs() < 1e-9);
            // `Altitude` is above the take-off, with its error.
            assert_eq!(row.altitude, Some(p.reported_altitude.0));
            assert!((p.reported_altitude.0 / p.true_altitude.0 - 1.0).abs() <= 0.15 + 1e-3);
            assert!(p.true_agl.0 >= 10.0);
            relief_shows += usize::from((p.true_agl.0 - p.true_altitude.0).abs() > 3.0);
        }
        assert!(
            relief_shows >= 4,
            "{relief_shows} photos off the take-off's height"
        );

        // A track takes off below its first photo too.
        let track = SimConfig {
            track: true,
            speed_mps: 5.0,
            ..cfg.clone()
        };
        let flown = simulate(&map, &track, &tmpdir("sim-slope-track"), |_| {}).unwrap();
        let takeoff = slope_height(flown[0].position);
        for p in &flown {
            let agl = takeoff + p.true_altitude.0 - slope_height(p.position);
            assert!((p.true_agl.0 - agl).abs() < 0.01, "{p:?}: {agl} m");
        }

        // A take-off point off the model is refused; so is an unknown field.
        let off = SimConfig {
            terrain: Some(SimTerrain {
                dem,
                takeoff: Some(LatLon::new(10.0, 10.0).unwrap()),
            }),
            ..cfg.clone()
        };
        let err = simulate(&map, &off, &dir, |_| {}).unwrap_err();
        assert!(err.to_string().contains("take-off point"), "{err}");
        let json = r#"{"terrain": {"dem": "dem.tif", "takeoff": {"lat": 60.5, "lon": 22.5}}}"#;
        let parsed: SimConfig = serde_json::from_str(json).unwrap();
        assert_eq!(
            parsed.terrain.unwrap().dem,
            std::path::PathBuf::from("dem.tif")
        );
        assert!(serde_json::from_str::<SimConfig>(r#"{"terrain": {"dem": "a", "x": 1}}"#).is_err());
    }

    #[test]
    fn level_terrain_renders_as_flat_ground() {
        let dem = write_hgt("sim-level-dem", |_, _| Some(250));
        let map = synthetic_map_on_slope("sim-level");
        let flat = small_config();
        let level = SimConfig {
            terrain: Some(SimTerrain {
                dem,
                takeoff: Some(LatLon::new(60.5, 22.5).unwrap()),
            }),
            ..flat.clone()
        };
        let (a, b) = (tmpdir("sim-level-flat"), tmpdir("sim-level-dem-out"));
        let flat_photos = simulate(&map, &flat, &a, |_| {}).unwrap();
        let level_photos = simulate(&map, &level, &b, |_| {}).unwrap();
        assert_eq!(flat_photos, level_photos);
        for p in &flat_photos {
            let read = |d: &Path| image::open(d.join(&p.file)).unwrap().to_rgb8();
            let (x, y) = (read(&a), read(&b));
            let worst = x
                .as_raw()
                .iter()
                .zip(y.as_raw())
                .map(|(u, v)| u.abs_diff(*v))
                .max();
            assert!(worst <= Some(2), "{}: {worst:?}", p.file);
        }
    }
}
