//! Simulated drone photos with ground truth, rendered from the map, for accuracy tests and
//! benchmarks.
//!
//! Every pixel's ray (true attitude, altitude and field of view) is cast onto flat ground with
//! [`Camera::pixel_to_ground`](wildfix_engine::camera::Camera::pixel_to_ground) and the map mosaic is sampled there ([`render_view`]). The look is
//! then changed the way a real photo differs from satellite imagery of another season and time
//! (brightness, contrast, gamma, saturation, colour cast, optical blur, sensor noise, JPEG), and
//! the metadata is written with the errors a real drone reports (compass bias and noise,
//! altitude error) next to the truth. One seed reproduces a whole set byte for byte.
//!
//! One module per job: `config` (what to simulate, [`SimConfig`]), `flight` (where each photo
//! is taken from), `render` (the view of the map from there, with `terrain` off the imagery),
//! `appearance` (the photometric changes), `metadata` (the [`METADATA_FILE`] rows); this file
//! ties them together in [`simulate`].

#![warn(missing_docs)]

mod appearance;
mod config;
mod flight;
mod metadata;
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
use wildfix_engine::map::Map;
use wildfix_engine::EngineError;
use wildfix_geo::{Attitude, Degrees, EastNorth, Heading, LatLon, Metres};

use crate::appearance::Look;
pub use crate::config::SimConfig;
use crate::flight::Planner;
pub use crate::metadata::TRUTH_COLUMNS;
pub use crate::render::render_view;
pub use wildfix_dataset::METADATA_FILE;

/// One simulated photo: what its metadata reports and the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimPhoto {
    /// File name inside the output folder (`sim_0000.jpg`, ...).
    pub file: String,
    /// True drone position (the `Latitude`/`Longitude` columns).
    pub position: LatLon,
    /// Altitude as reported, with its error (`Altitude`).
    pub reported_altitude: Metres,
    /// True gimbal roll in degrees (`Gimball_Roll`).
    pub gimbal_roll_deg: f64,
    /// Camera heading as reported, with compass bias and noise (`Gimball_Yaw`, `Flight_Yaw`).
    pub reported_yaw: Heading,
    /// True gimbal pitch in degrees, -90 = nadir (`Gimball_Pitch`).
    pub gimbal_pitch_deg: f64,
    /// True horizontal field of view in degrees (`Hfov_Deg`).
    pub hfov_deg: f64,
    /// True camera heading (`True_Yaw`).
    pub true_yaw: Heading,
    /// True altitude above ground (`True_Altitude`).
    pub true_altitude: Metres,
    /// Whether the photo is over imagery and should be localized (`Localizable`).
    pub localizable: bool,
    /// Capture time in seconds from the first photo (`Timestamp_s`).
    pub timestamp_s: f64,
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
    std::fs::create_dir_all(out_dir).map_err(|e| EngineError::io(out_dir, e))?;
    let camera = cfg.camera();
    let mut photos = Vec::with_capacity(shots.len());
    for (i, shot) in shots.iter().enumerate() {
        // A generator per photo keeps its look independent of how placement consumed randomness.
        let mut rng =
            SmallRng::seed_from_u64(cfg.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let position = planner
            .latlon(shot.pos)
            .ok_or_else(|| off_globe(shot.pos))?;
        let view = render_view(&mosaic, &camera, &shot.attitude, shot.altitude, position);
        let look = Look::draw(&mut rng, cfg);
        let image = look.apply(&view, cfg.noise_sigma, &mut rng);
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
            hfov_deg: cfg.hfov_deg,
            true_yaw: shot.attitude.yaw,
            true_altitude: shot.altitude,
            localizable: shot.localizable,
            timestamp_s: i as f64 * cfg.interval_s,
        });
        progress(i + 1);
    }
    metadata::write_metadata(out_dir, &photos)?;
    Ok(photos)
}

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

fn off_globe(p: EastNorth) -> EngineError {
    EngineError::Map(format!(
        "simulated position {:.0} m east, {:.0} m north of the map centre is not a valid lat/lon",
        p.east.0, p.north.0
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{small_config, synthetic_map, tmpdir};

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
}
