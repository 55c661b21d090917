//! What to simulate: [`SimConfig`], its defaults and the range check of every field.

use serde::{Deserialize, Serialize};
use wildfix_engine::camera::Camera;
use wildfix_engine::EngineError;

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
