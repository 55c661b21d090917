//! Simulated drone photos with ground truth, rendered from the map, for accuracy tests and
//! benchmarks.
//!
//! Every pixel's ray (true attitude, altitude and field of view) is cast onto flat ground with
//! [`Camera::pixel_to_ground`] and the map mosaic is sampled there ([`render_view`]). The look is
//! then changed the way a real photo differs from satellite imagery of another season and time
//! (brightness, contrast, gamma, saturation, colour cast, optical blur, sensor noise, JPEG), and
//! the metadata is written with the errors a real drone reports (compass bias and noise,
//! altitude error) next to the truth. One seed reproduces a whole set byte for byte.

use std::fs::File;
use std::io::BufWriter;
use std::num::NonZeroUsize;
use std::path::Path;

use image::codecs::jpeg::JpegEncoder;
use image::RgbImage;
use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::camera::{Attitude, Camera, PhotoPx};
use crate::map::{Map, MapPx, Mosaic};
use crate::EngineError;
use wildfix_geo::{EastNorth, Heading, LatLon, Metres};

/// Name of the metadata file [`simulate`] writes next to the photos.
pub const METADATA_FILE: &str = "photo_metadata.csv";

/// Columns of [`METADATA_FILE`]: WildNav's ten in its order, then the simulator's truth.
pub const METADATA_COLUMNS: [&str; 15] = [
    "Filename",
    "Latitude",
    "Longitude",
    "Altitude",
    "Gimball_Roll",
    "Gimball_Yaw",
    "Gimball_Pitch",
    "Flight_Roll",
    "Flight_Yaw",
    "Flight_Pitch",
    "Hfov_Deg",
    "True_Yaw",
    "True_Altitude",
    "Localizable",
    "Timestamp_s",
];

/// A localizable photo has its nadir on imagery and at least this share of its footprint covered.
const MIN_COVERED_LOCALIZABLE: f64 = 0.7;
/// An out-of-map photo has its nadir off imagery and at most this share of its footprint covered.
const MAX_COVERED_OFF_MAP: f64 = 0.2;
/// Photo pixels probed (columns, rows) to estimate how much of a footprint is covered.
const COVERAGE_GRID: (u32, u32) = (9, 7);
/// Random positions tried before giving up on placing one photo.
const MAX_PLACEMENT_ATTEMPTS: usize = 50_000;
/// Most sub-samples per photo pixel along each axis.
const MAX_SUPERSAMPLING: u32 = 4;
/// Colour of rays that miss the ground (only with strong tilt and a wide field of view).
const SKY: [f32; 3] = [196.0, 208.0, 222.0];

/// What to simulate. Every field has a default ([`SimConfig::default`]), so a partial
/// serialized config is enough. Symmetric ranges ("up to x") are drawn uniformly in `[-x, x]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    /// Number of photos.
    pub count: usize,
    /// Seed of every random choice; the same seed gives the same photos and metadata.
    pub seed: u64,
    /// Photo width in pixels.
    pub width: u32,
    /// Photo height in pixels.
    pub height: u32,
    /// True horizontal field of view of the camera in degrees (written as `Hfov_Deg`).
    pub hfov_deg: f64,
    /// Nominal flight altitude above ground in metres.
    pub altitude_m: f64,
    /// True altitude deviates from `altitude_m` by up to this many metres (in track mode it
    /// drifts smoothly within this band).
    pub altitude_jitter_m: f64,
    /// True gimbal pitch deviates from -90 (nadir) by up to this many degrees.
    pub pitch_jitter_deg: f64,
    /// True gimbal roll is up to this many degrees.
    pub roll_jitter_deg: f64,
    /// Systematic compass error: reported heading = true heading + this + noise, in degrees.
    pub heading_bias_deg: f64,
    /// Reported heading has up to this many degrees of random error on top of the bias.
    pub heading_noise_deg: f64,
    /// Reported altitude is off by up to this fraction of the true altitude.
    pub altitude_error_frac: f64,
    /// Brightness offset of up to this fraction of full scale.
    pub brightness: f64,
    /// Contrast is scaled by a factor in `[1 - contrast, 1 + contrast]`.
    pub contrast: f64,
    /// Gamma is in `[1 / (1 + gamma), 1 + gamma]`.
    pub gamma: f64,
    /// Colour saturation is scaled by a factor in `[1 - saturation, 1 + saturation]`.
    pub saturation: f64,
    /// Each colour channel is shifted by up to this fraction of full scale (a colour cast, as
    /// from another season or white balance).
    pub colour_shift: f64,
    /// Gaussian blur sigma in photo pixels, drawn from `[min, max]`.
    pub blur_sigma_px: (f64, f64),
    /// Standard deviation of the added gaussian sensor noise, in 8-bit units.
    pub noise_sigma: f64,
    /// JPEG quality, drawn from `[min, max]` (1..=100).
    pub jpeg_quality: (u8, u8),
    /// Share of photos placed with the point below the drone over a hole or outside the map and
    /// at most 20% of the footprint on imagery ("not localizable"). In track mode it is the
    /// chance that the next waypoint is such a place.
    pub out_of_map_fraction: f64,
    /// When true, photos follow one continuous flight (straight legs between random waypoints,
    /// the camera facing the direction of travel) instead of independent random positions
    /// and headings.
    pub track: bool,
    /// Ground speed of the track in metres per second.
    pub speed_mps: f64,
    /// Seconds between photos (`Timestamp_s` of photo `i` is `i * interval_s`).
    pub interval_s: f64,
    /// Ground resolution in metres per pixel of the mosaic the photos are rendered from.
    pub render_gsd_m: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            count: 100,
            seed: 0,
            width: 640,
            height: 480,
            hfov_deg: 80.0,
            altitude_m: 120.0,
            altitude_jitter_m: 5.0,
            pitch_jitter_deg: 3.0,
            roll_jitter_deg: 2.0,
            heading_bias_deg: 15.0,
            heading_noise_deg: 5.0,
            altitude_error_frac: 0.15,
            brightness: 0.12,
            contrast: 0.25,
            gamma: 0.3,
            saturation: 0.4,
            colour_shift: 0.06,
            blur_sigma_px: (0.0, 1.0),
            noise_sigma: 3.0,
            jpeg_quality: (70, 95),
            out_of_map_fraction: 0.1,
            track: false,
            speed_mps: 10.0,
            interval_s: 2.0,
            render_gsd_m: 0.2,
        }
    }
}

impl SimConfig {
    /// Checks every field's range; [`EngineError::Invalid`] names the first bad one.
    pub fn validate(&self) -> Result<(), EngineError> {
        fn within(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), EngineError> {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(EngineError::Invalid(format!(
                    "simulation {name} must be in [{lo}, {hi}], got {v}"
                )))
            }
        }
        fn span(name: &str, (lo, hi): (f64, f64), min: f64, max: f64) -> Result<(), EngineError> {
            within(name, lo, min, max)?;
            within(name, hi, lo, max)
        }
        if !(1..=100_000).contains(&self.count) {
            return Err(EngineError::Invalid(format!(
                "simulation count must be in 1..=100000, got {}",
                self.count
            )));
        }
        within("width", f64::from(self.width), 16.0, 8192.0)?;
        within("height", f64::from(self.height), 16.0, 8192.0)?;
        if !(self.hfov_deg > 10.0 && self.hfov_deg < 170.0) {
            return Err(EngineError::Invalid(format!(
                "simulation hfov_deg must be in (10, 170), got {}",
                self.hfov_deg
            )));
        }
        if !(self.altitude_m.is_finite() && self.altitude_m > 0.0) {
            return Err(EngineError::Invalid(format!(
                "simulation altitude_m must be > 0, got {}",
                self.altitude_m
            )));
        }
        // Keeps the true altitude positive.
        within(
            "altitude_jitter_m",
            self.altitude_jitter_m,
            0.0,
            0.9 * self.altitude_m,
        )?;
        within("pitch_jitter_deg", self.pitch_jitter_deg, 0.0, 30.0)?;
        within("roll_jitter_deg", self.roll_jitter_deg, 0.0, 30.0)?;
        within("heading_bias_deg", self.heading_bias_deg, -360.0, 360.0)?;
        within("heading_noise_deg", self.heading_noise_deg, 0.0, 180.0)?;
        within("altitude_error_frac", self.altitude_error_frac, 0.0, 0.9)?;
        within("brightness", self.brightness, 0.0, 0.5)?;
        within("contrast", self.contrast, 0.0, 0.9)?;
        within("gamma", self.gamma, 0.0, 2.0)?;
        within("saturation", self.saturation, 0.0, 1.0)?;
        within("colour_shift", self.colour_shift, 0.0, 0.5)?;
        span("blur_sigma_px", self.blur_sigma_px, 0.0, 10.0)?;
        within("noise_sigma", self.noise_sigma, 0.0, 64.0)?;
        let (q_lo, q_hi) = self.jpeg_quality;
        span(
            "jpeg_quality",
            (f64::from(q_lo), f64::from(q_hi)),
            1.0,
            100.0,
        )?;
        within("out_of_map_fraction", self.out_of_map_fraction, 0.0, 1.0)?;
        within("speed_mps", self.speed_mps, 0.01, 200.0)?;
        within("interval_s", self.interval_s, 0.001, 3600.0)?;
        within("render_gsd_m", self.render_gsd_m, 0.02, 10.0)
    }

    /// The simulated camera (true field of view).
    pub fn camera(&self) -> Camera {
        Camera {
            width: self.width,
            height: self.height,
            hfov_deg: self.hfov_deg,
        }
    }
}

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
            pitch_deg: self.gimbal_pitch_deg,
            roll_deg: self.gimbal_roll_deg,
        }
    }

    fn csv_row(&self) -> String {
        format!(
            "{},{:.10},{:.10},{:+.2},{:+.2},{:+.2},{:+.2},+0.00,{:+.2},+0.00,{},{:+.2},{:.2},{},{:.3}\n",
            self.file,
            self.position.lat_deg(),
            self.position.lon_deg(),
            self.reported_altitude.0,
            self.gimbal_roll_deg,
            signed(self.reported_yaw),
            self.gimbal_pitch_deg,
            signed(self.reported_yaw),
            self.hfov_deg,
            signed(self.true_yaw),
            self.true_altitude.0,
            self.localizable,
            self.timestamp_s,
        )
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
            gimbal_roll_deg: shot.attitude.roll_deg,
            reported_yaw,
            gimbal_pitch_deg: shot.attitude.pitch_deg,
            hfov_deg: cfg.hfov_deg,
            true_yaw: shot.attitude.yaw,
            true_altitude: shot.altitude,
            localizable: shot.localizable,
            timestamp_s: i as f64 * cfg.interval_s,
        });
        progress(i + 1);
    }
    let mut csv = METADATA_COLUMNS.join(",");
    csv.push('\n');
    for p in &photos {
        csv.push_str(&p.csv_row());
    }
    let path = out_dir.join(METADATA_FILE);
    std::fs::write(&path, csv).map_err(|e| EngineError::io(&path, e))?;
    Ok(photos)
}

/// The photo a camera at `position`, `altitude` above flat ground, sees of the mosaic, without
/// photometric changes. Ground off the imagery is drawn as a synthetic forest/field texture
/// (fixed, so views of it are repeatable) and rays above the horizon as sky. When a photo pixel
/// spans more than a mosaic pixel, it averages up to 4x4 sub-samples against aliasing.
pub fn render_view(
    mosaic: &Mosaic,
    camera: &Camera,
    attitude: &Attitude,
    altitude: Metres,
    position: LatLon,
) -> RgbImage {
    let (w, h) = (camera.width, camera.height);
    let mut image = RgbImage::new(w, h);
    if w == 0 || h == 0 {
        return image;
    }
    let n = supersampling(mosaic, camera, attitude, altitude);
    let threads = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
    let rows_per_chunk = (h as usize).div_ceil(threads);
    let row_len = w as usize * 3;
    std::thread::scope(|scope| {
        for (chunk_index, chunk) in image.chunks_mut(rows_per_chunk * row_len).enumerate() {
            scope.spawn(move || {
                for (r, row) in chunk.chunks_mut(row_len).enumerate() {
                    let y = (chunk_index * rows_per_chunk + r) as f64;
                    for (x, out) in row.chunks_exact_mut(3).enumerate() {
                        let mut acc = [0f32; 3];
                        for sy in 0..n {
                            for sx in 0..n {
                                let px = PhotoPx {
                                    x: x as f64 + (f64::from(sx) + 0.5) / f64::from(n),
                                    y: y + (f64::from(sy) + 0.5) / f64::from(n),
                                };
                                let colour = camera
                                    .pixel_to_ground(px, attitude, altitude)
                                    .and_then(|g| position.moved_by(g).ok())
                                    .map_or(SKY, |p| ground_colour(mosaic, mosaic.georef.to_px(p)));
                                for (a, c) in acc.iter_mut().zip(colour) {
                                    *a += c;
                                }
                            }
                        }
                        let scale = 1.0 / (n * n) as f32;
                        for (o, a) in out.iter_mut().zip(acc) {
                            *o = (a * scale).round().clamp(0.0, 255.0) as u8;
                        }
                    }
                }
            });
        }
    });
    image
}

/// Sub-samples per axis so that they are no farther apart on the ground than a mosaic pixel,
/// judged at the image corners and centre where the pixel footprint is largest.
fn supersampling(mosaic: &Mosaic, camera: &Camera, attitude: &Attitude, altitude: Metres) -> u32 {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let mut widest = 0f64;
    for (x, y) in [
        (0.5, 0.5),
        (w - 0.5, 0.5),
        (0.5, h - 0.5),
        (w - 0.5, h - 0.5),
        (w / 2.0, h / 2.0),
    ] {
        let ground = |dx: f64, dy: f64| {
            camera.pixel_to_ground(
                PhotoPx {
                    x: x + dx,
                    y: y + dy,
                },
                attitude,
                altitude,
            )
        };
        let (Some(a), Some(b), Some(c)) = (ground(0.0, 0.0), ground(1.0, 0.0), ground(0.0, 1.0))
        else {
            // Horizon in view: ground near it is arbitrarily coarse.
            return MAX_SUPERSAMPLING;
        };
        let dist = |p: EastNorth, q: EastNorth| (p.east.0 - q.east.0).hypot(p.north.0 - q.north.0);
        widest = widest.max(dist(a, b)).max(dist(a, c));
    }
    ((widest / mosaic.georef.gsd().0).ceil() as u32).clamp(1, MAX_SUPERSAMPLING)
}

/// Bilinear colour at a mosaic position. Neighbours outside the imagery contribute the
/// unknown-terrain texture instead of the mosaic's black, so hole edges show no dark seam.
fn ground_colour(mosaic: &Mosaic, p: MapPx) -> [f32; 3] {
    let (w, h) = (
        i64::from(mosaic.image.width()),
        i64::from(mosaic.image.height()),
    );
    let (x, y) = (p.x - 0.5, p.y - 0.5);
    let (xf, yf) = (x.floor(), y.floor());
    let (fx, fy) = ((x - xf) as f32, (y - yf) as f32);
    let (x0, y0) = (xf as i64, yf as i64);
    let (pixels, coverage) = (mosaic.image.as_raw(), mosaic.coverage.as_raw());
    let mut acc = [0f32; 3];
    let mut missing = 0f32;
    for (dx, dy, weight) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (xx, yy) = (x0 + dx, y0 + dy);
        let index = ((0..w).contains(&xx) && (0..h).contains(&yy)).then(|| (yy * w + xx) as usize);
        if let Some(index) = index.filter(|&i| coverage[i] > 0) {
            for (a, &v) in acc.iter_mut().zip(&pixels[index * 3..index * 3 + 3]) {
                *a += weight * f32::from(v);
            }
        } else {
            missing += weight;
        }
    }
    if missing > 0.0 {
        let gsd = mosaic.georef.gsd().0;
        for (a, t) in acc.iter_mut().zip(terrain(p.x * gsd, p.y * gsd)) {
            *a += missing * t;
        }
    }
    acc
}

/// Plausible ground where the map has no imagery: forest with crown texture, meadow and bare
/// soil patches, from value noise in metres east (`x`) and south (`y`) of the mosaic corner.
fn terrain(x: f64, y: f64) -> [f32; 3] {
    const FOREST: [f32; 3] = [48.0, 64.0, 38.0];
    const MEADOW: [f32; 3] = [122.0, 124.0, 80.0];
    const SOIL: [f32; 3] = [112.0, 106.0, 92.0];
    let cover =
        0.65 * value_noise(x / 70.0, y / 70.0, 1) + 0.35 * value_noise(x / 23.0, y / 23.0, 2);
    let forest = smoothstep(0.42, 0.58, cover);
    let soil = smoothstep(0.62, 0.75, value_noise(x / 45.0, y / 45.0, 3));
    let crowns = value_noise(x / 2.5, y / 2.5, 4);
    let grain = value_noise(x / 0.7, y / 0.7, 5);
    // Fields vary in brightness over tens of metres, forest in crowns of a few metres.
    let patches = value_noise(x / 9.0, y / 9.0, 6);
    let shade = 1.0
        + forest * (crowns - 0.5) * 0.8
        + (1.0 - forest) * (patches - 0.5) * 0.3
        + (grain - 0.5) * 0.25;
    std::array::from_fn(|c| {
        let field = MEADOW[c] + (SOIL[c] - MEADOW[c]) * soil;
        (field + (FOREST[c] - field) * forest) * shade
    })
}

/// Smoothly interpolated lattice noise in `[0, 1]`.
fn value_noise(x: f64, y: f64, salt: u64) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (tx, ty) = (
        smoothstep(0.0, 1.0, (x - xf) as f32),
        smoothstep(0.0, 1.0, (y - yf) as f32),
    );
    let (xi, yi) = (xf as i64, yf as i64);
    let v = |dx: i64, dy: i64| lattice_hash(xi + dx, yi + dy, salt);
    let top = v(0, 0) + (v(1, 0) - v(0, 0)) * tx;
    let bottom = v(0, 1) + (v(1, 1) - v(0, 1)) * tx;
    top + (bottom - top) * ty
}

/// A fixed pseudo-random value in `[0, 1)` per lattice point (splitmix64 finaliser).
fn lattice_hash(x: i64, y: i64, salt: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A photo's photometric difference from the map imagery.
struct Look {
    brightness: f32,
    contrast: f32,
    gamma: f32,
    saturation: f32,
    shift: [f32; 3],
    blur_sigma: f64,
    quality: u8,
}

impl Look {
    fn draw(rng: &mut SmallRng, cfg: &SimConfig) -> Self {
        let gamma_log = (1.0 + cfg.gamma).ln();
        Self {
            brightness: sym(rng, cfg.brightness) as f32,
            contrast: (1.0 + sym(rng, cfg.contrast)) as f32,
            gamma: sym(rng, gamma_log).exp() as f32,
            saturation: (1.0 + sym(rng, cfg.saturation)) as f32,
            shift: std::array::from_fn(|_| sym(rng, cfg.colour_shift) as f32),
            blur_sigma: rng.random_range(cfg.blur_sigma_px.0..=cfg.blur_sigma_px.1),
            quality: rng.random_range(cfg.jpeg_quality.0..=cfg.jpeg_quality.1),
        }
    }

    /// Colour changes (scene), then blur (optics), then noise (sensor).
    fn apply(&self, image: &RgbImage, noise_sigma: f64, rng: &mut SmallRng) -> RgbImage {
        let mut values: Vec<f32> = image
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / 255.0)
            .collect();
        for p in values.chunks_exact_mut(3) {
            let luma = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
            for (v, shift) in p.iter_mut().zip(self.shift) {
                let coloured = luma + self.saturation * (*v - luma) + shift;
                let stretched = (coloured - 0.5) * self.contrast + 0.5 + self.brightness;
                *v = stretched.clamp(0.0, 1.0).powf(self.gamma);
            }
        }
        if self.blur_sigma > 0.05 {
            gaussian_blur(&mut values, image.width() as usize, self.blur_sigma);
        }
        let mut out = image.clone();
        for (o, v) in out.iter_mut().zip(values) {
            let noisy = f64::from(v) * 255.0 + noise_sigma * gaussian(rng);
            *o = noisy.round().clamp(0.0, 255.0) as u8;
        }
        out
    }
}

/// Separable gaussian blur of interleaved RGB values, edges clamped.
fn gaussian_blur(values: &mut [f32], width: usize, sigma: f64) {
    let height = values.len() / (width * 3);
    let radius = (3.0 * sigma).ceil() as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let pass = |src: &[f32], dst: &mut [f32], along_x: bool| {
        for y in 0..height {
            for x in 0..width {
                let mut acc = [0f32; 3];
                for (k, weight) in kernel.iter().enumerate() {
                    let offset = k as isize - radius;
                    let (sx, sy) = if along_x {
                        (
                            (x as isize + offset).clamp(0, width as isize - 1) as usize,
                            y,
                        )
                    } else {
                        (
                            x,
                            (y as isize + offset).clamp(0, height as isize - 1) as usize,
                        )
                    };
                    let i = (sy * width + sx) * 3;
                    for (a, v) in acc.iter_mut().zip(&src[i..i + 3]) {
                        *a += weight * v;
                    }
                }
                let i = (y * width + x) * 3;
                dst[i..i + 3].copy_from_slice(&acc);
            }
        }
    };
    let mut tmp = vec![0f32; values.len()];
    pass(values, &mut tmp, true);
    pass(&tmp, values, false);
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut SmallRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Uniform in `[-a, a]` (`a >= 0`).
fn sym(rng: &mut SmallRng, a: f64) -> f64 {
    rng.random_range(-a..=a)
}

/// Rounds to the metadata's two decimals, so the truth written equals the truth rendered.
fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}

/// A heading in WildNav's signed form, `(-180, 180]`.
fn signed(h: Heading) -> f64 {
    let d = h.degrees();
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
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

/// One planned photo: true pose and whether it counts as localizable.
struct Shot {
    /// Drone position relative to the map centre.
    pos: EastNorth,
    attitude: Attitude,
    altitude: Metres,
    localizable: bool,
}

/// Where a placement must put the photo.
#[derive(Clone, Copy, PartialEq)]
enum Want {
    OnMap,
    OffMap,
}

/// Chooses drone positions on the local plane around the map centre.
struct Planner<'a> {
    map: &'a Map,
    camera: Camera,
    origin: LatLon,
    /// South-west and north-east corners of the map's bounding box.
    south_west: EastNorth,
    north_east: EastNorth,
    /// How far beyond the bounding box off-map positions may lie: just far enough that a
    /// whole footprint fits outside, so tracks leaving the map come back soon.
    margin: f64,
}

impl<'a> Planner<'a> {
    fn new(map: &'a Map, cfg: &SimConfig) -> Result<Self, EngineError> {
        let (nw, se) = map.bounds();
        let (north, west, south, east) = (nw.lat_deg(), nw.lon_deg(), se.lat_deg(), se.lon_deg());
        let corner = |lat, lon| LatLon::new(lat, lon).map_err(|e| EngineError::Map(e.to_string()));
        let origin = corner((north + south) / 2.0, (west + east) / 2.0)?;
        let camera = cfg.camera();
        let tilted = Attitude {
            yaw: Heading::default(),
            pitch_deg: -90.0 + cfg.pitch_jitter_deg,
            roll_deg: cfg.roll_jitter_deg,
        };
        let high = Metres(cfg.altitude_m + cfg.altitude_jitter_m);
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        let reach = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .into_iter()
            .filter_map(|(x, y)| camera.pixel_to_ground(PhotoPx { x, y }, &tilted, high))
            .map(|g| g.norm().0)
            .fold(0.0, f64::max);
        Ok(Self {
            map,
            camera,
            origin,
            south_west: origin.offset_to(corner(south, west)?),
            north_east: origin.offset_to(corner(north, east)?),
            margin: 1.25 * reach,
        })
    }

    fn latlon(&self, p: EastNorth) -> Option<LatLon> {
        self.origin.moved_by(p).ok()
    }

    /// Whether the point below the drone is on imagery, and the covered share of the footprint.
    fn coverage(&self, pos: EastNorth, attitude: &Attitude, altitude: Metres) -> (bool, f64) {
        let Some(nadir) = self.latlon(pos) else {
            return (false, 0.0);
        };
        let (cols, rows) = COVERAGE_GRID;
        let mut covered = 0;
        for r in 0..rows {
            for c in 0..cols {
                let px = PhotoPx {
                    x: (f64::from(c) + 0.5) / f64::from(cols) * f64::from(self.camera.width),
                    y: (f64::from(r) + 0.5) / f64::from(rows) * f64::from(self.camera.height),
                };
                let hit = self
                    .camera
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

    fn is_localizable(&self, pos: EastNorth, attitude: &Attitude, altitude: Metres) -> bool {
        let (nadir, share) = self.coverage(pos, attitude, altitude);
        nadir && share >= MIN_COVERED_LOCALIZABLE
    }

    /// A random position meeting `want`; `attitude_at` gives the attitude there, or `None` to
    /// reject the position outright.
    fn place(
        &self,
        rng: &mut SmallRng,
        want: Want,
        altitude: Metres,
        mut attitude_at: impl FnMut(EastNorth) -> Option<Attitude>,
    ) -> Result<(EastNorth, Attitude), EngineError> {
        let m = if want == Want::OffMap {
            self.margin
        } else {
            0.0
        };
        for _ in 0..MAX_PLACEMENT_ATTEMPTS {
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
            let (nadir, share) = self.coverage(pos, &attitude, altitude);
            let ok = match want {
                Want::OnMap => nadir && share >= MIN_COVERED_LOCALIZABLE,
                Want::OffMap => !nadir && share <= MAX_COVERED_OFF_MAP,
            };
            if ok {
                return Ok((pos, attitude));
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
            pitch_deg: round2(-90.0 + sym(rng, cfg.pitch_jitter_deg)),
            roll_deg: round2(sym(rng, cfg.roll_jitter_deg)),
        }
    }

    /// Independent photos: random heading and position; the out-of-map share chosen exactly.
    fn independent(&self, cfg: &SimConfig) -> Result<Vec<Shot>, EngineError> {
        let mut rng = SmallRng::seed_from_u64(cfg.seed);
        let off_count = (cfg.count as f64 * cfg.out_of_map_fraction).round() as usize;
        let mut off_map: Vec<bool> = (0..cfg.count).map(|i| i < off_count).collect();
        off_map.shuffle(&mut rng);
        off_map
            .into_iter()
            .map(|off| {
                let yaw = rng.random_range(0.0..360.0);
                let attitude = Self::attitude(&mut rng, cfg, yaw);
                let altitude = Metres(round2(
                    cfg.altitude_m + sym(&mut rng, cfg.altitude_jitter_m),
                ));
                let want = if off { Want::OffMap } else { Want::OnMap };
                let (pos, attitude) = self.place(&mut rng, want, altitude, |_| Some(attitude))?;
                Ok(Shot {
                    pos,
                    attitude,
                    altitude,
                    localizable: !off,
                })
            })
            .collect()
    }

    /// One continuous flight: straight legs at `speed_mps` between random waypoints, the camera
    /// facing the direction of travel. Each photo is localizable when its own footprint is.
    fn track(&self, cfg: &SimConfig) -> Result<Vec<Shot>, EngineError> {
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
            self.place(rng, want, nominal, |to| {
                (distance(from, to) >= min_leg).then(|| Attitude::nadir(bearing(from, to)))
            })
            .map(|(pos, _)| pos)
        };
        let start_yaw = Heading::from_degrees(rng.random_range(0.0..360.0)).unwrap_or_default();
        let (mut pos, _) = self.place(&mut rng, Want::OnMap, nominal, |_| {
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
            let localizable = self.is_localizable(pos, &attitude, altitude);
            shots.push(Shot {
                pos,
                attitude,
                altitude,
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
    use std::path::PathBuf;

    use image::{imageops, Rgb};

    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wildfix-sim-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Two ~111 m square tiles side by side at 0.5 m/px: a colour gradient (west) and a
    /// texture (east).
    fn synthetic_map(name: &str) -> Map {
        let d = tmpdir(name);
        RgbImage::from_fn(222, 222, |x, y| Rgb([x as u8, y as u8, 90]))
            .save(d.join("a.png"))
            .unwrap();
        RgbImage::from_fn(222, 222, |x, y| {
            let (fx, fy) = (f64::from(x), f64::from(y));
            Rgb([
                (128.0 + 100.0 * (fx / 7.0).sin()) as u8,
                (128.0 + 100.0 * (fy / 5.0 + fx / 11.0).sin()) as u8,
                if (x / 16 + y / 16) % 2 == 0 { 40 } else { 210 },
            ])
        })
        .save(d.join("b.png"))
        .unwrap();
        std::fs::write(
            d.join("map.csv"),
            "Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long\n\
             a.png,60.0010,22.0000,60.0000,22.0020\nb.png,60.0010,22.0020,60.0000,22.0040\n",
        )
        .unwrap();
        Map::from_csv(&d.join("map.csv")).unwrap()
    }

    fn small_config() -> SimConfig {
        SimConfig {
            count: 8,
            width: 48,
            height: 36,
            hfov_deg: 60.0,
            altitude_m: 40.0,
            altitude_jitter_m: 2.0,
            render_gsd_m: 0.5,
            out_of_map_fraction: 0.5,
            ..SimConfig::default()
        }
    }

    fn heading(deg: f64) -> Heading {
        Heading::from_degrees(deg).unwrap()
    }

    #[test]
    fn nadir_view_reproduces_the_map() {
        let map = synthetic_map("nadir");
        let mosaic = map.mosaic(Metres(0.5), |_| {}).unwrap();
        let camera = Camera {
            width: 48,
            height: 36,
            hfov_deg: 60.0,
        };
        let (alt, pos) = (Metres(40.0), LatLon::new(60.0005, 22.0010).unwrap());
        let view = render_view(&mosaic, &camera, &Attitude::nadir(heading(0.0)), alt, pos);
        // Tile a's red is its pixel column and green its row: compare each photo pixel with the
        // tile pixel under it, computed here from first principles (north up, east right).
        let gsd = alt.0 / camera.focal_px();
        let mut worst = 0f64;
        for (x, y, p) in view.enumerate_pixels() {
            let ground = EastNorth {
                east: Metres((f64::from(x) + 0.5 - 24.0) * gsd),
                north: Metres(-(f64::from(y) + 0.5 - 18.0) * gsd),
            };
            let g = pos.moved_by(ground).unwrap();
            let col = (g.lon_deg() - 22.0) / 0.002 * 222.0 - 0.5;
            let row = (60.001 - g.lat_deg()) / 0.001 * 222.0 - 0.5;
            worst = worst
                .max((f64::from(p[0]) - col).abs())
                .max((f64::from(p[1]) - row).abs());
            assert_eq!(p[2], 90);
        }
        assert!(worst < 2.5, "largest colour error {worst}");
    }

    #[test]
    fn heading_rotates_the_view() {
        let map = synthetic_map("rotate");
        let mosaic = map.mosaic(Metres(0.5), |_| {}).unwrap();
        // Square, so a quarter turn maps the image onto itself.
        let camera = Camera {
            width: 40,
            height: 40,
            hfov_deg: 60.0,
        };
        let (alt, pos) = (Metres(40.0), LatLon::new(60.0005, 22.0030).unwrap());
        let north = render_view(&mosaic, &camera, &Attitude::nadir(heading(0.0)), alt, pos);
        let east = render_view(&mosaic, &camera, &Attitude::nadir(heading(90.0)), alt, pos);
        // Heading east puts east (the heading-0 view's right side) at the top: a quarter turn
        // counter-clockwise.
        let turned = imageops::rotate270(&north);
        let diffs: Vec<u8> = turned
            .as_raw()
            .iter()
            .zip(east.as_raw())
            .map(|(a, b)| a.abs_diff(*b))
            .collect();
        let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64;
        assert!(mean < 0.5 && diffs.iter().all(|&d| d <= 3), "mean {mean}");
        // And it is not trivially equal to the unturned view.
        let unturned = north
            .as_raw()
            .iter()
            .zip(east.as_raw())
            .filter(|(a, b)| a.abs_diff(**b) > 20)
            .count();
        assert!(unturned > diffs.len() / 10);
    }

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
            let (nadir, share) = planner.coverage(pos, &p.true_attitude(), p.true_altitude);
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
    fn metadata_csv_has_wildnav_columns_and_one_row_per_photo() {
        let map = synthetic_map("csv");
        let cfg = small_config();
        let dir = tmpdir("csv-out");
        let mut done = Vec::new();
        let photos = simulate(&map, &cfg, &dir, |n| done.push(n)).unwrap();
        assert_eq!(done, (1..=cfg.count).collect::<Vec<_>>());
        let mut reader = csv::Reader::from_path(dir.join(METADATA_FILE)).unwrap();
        assert_eq!(
            reader.headers().unwrap().iter().collect::<Vec<_>>(),
            METADATA_COLUMNS
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), cfg.count);
        for (row, p) in rows.iter().zip(&photos) {
            let num = |c: usize| row[c].parse::<f64>().unwrap();
            assert_eq!(row[0], p.file);
            assert!(dir.join(&p.file).is_file());
            assert!(
                (num(1) - p.position.lat_deg()).abs() < 1e-9
                    && (num(2) - p.position.lon_deg()).abs() < 1e-9
            );
            assert!((num(3) - p.reported_altitude.0).abs() < 1e-9);
            assert!(
                (num(4) - p.gimbal_roll_deg).abs() < 1e-9
                    && (num(6) - p.gimbal_pitch_deg).abs() < 1e-9
            );
            assert!(heading(num(5)).difference(p.reported_yaw).abs() < 1e-6);
            assert!(heading(num(11)).difference(p.true_yaw).abs() < 1e-6);
            // Reported heading carries the bias and at most the noise on top.
            assert!((p.reported_yaw.difference(p.true_yaw) - 15.0).abs() <= 5.0 + 0.01);
            assert!((p.reported_altitude.0 / p.true_altitude.0 - 1.0).abs() <= 0.15 + 1e-3);
            assert!((num(10) - 60.0).abs() < 1e-12 && (num(12) - p.true_altitude.0).abs() < 1e-9);
            assert_eq!(row[13].parse::<bool>().unwrap(), p.localizable);
            assert!((num(14) - p.timestamp_s).abs() < 1e-9);
            assert!(row[3].starts_with('+') && row[6].starts_with('-'));
        }
    }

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
                planner.is_localizable(pos, &p.true_attitude(), p.true_altitude)
            );
        }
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
