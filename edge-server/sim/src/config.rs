//! What to simulate: [`SimConfig`], its defaults and the range check of every field.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use wildfix_engine::camera::Camera;
use wildfix_engine::EngineError;
use wildfix_geo::LatLon;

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
    /// When set, each photo's true field of view is drawn uniformly from `[min, max]`
    /// degrees instead of `hfov_deg` (a fleet of cameras, a zoom).
    pub hfov_range_deg: Option<(f64, f64)>,
    /// Whether the true field of view is written as `Hfov_Deg`, which the engine reads. When
    /// false the engine must do without it; the truth is in `True_Hfov_Deg` either way.
    pub report_hfov: bool,
    /// Nominal flight altitude above ground in metres (above the take-off point with
    /// `terrain`).
    pub altitude_m: f64,
    /// When set, each photo's nominal altitude is drawn log-uniformly (as many photos per
    /// doubling of height) from `[min, max]` metres instead of `altitude_m`, and
    /// `altitude_jitter_m` scales with it. Independent photos only. Photos too high for 70%
    /// of their footprint to fit on the imagery are placed where most of it does, and count
    /// as localizable only by `min_localizable_share`.
    pub altitude_range_m: Option<(f64, f64)>,
    /// True altitude deviates from the nominal one by up to this many metres (in track mode
    /// it drifts smoothly within this band).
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
    /// A photo is localizable when the point below it is on imagery and at least this share
    /// of its footprint is. Above `MAX_COVERED_OFF_MAP` (0.2) so off-map photos never are.
    pub min_localizable_share: f64,
    /// Haze: airlight blended in with this strength at the nadir, more along longer
    /// (slanted) lines of sight.
    pub haze: Condition,
    /// Thin clouds: the strength is the share of the photo under cloud; each cloud also casts
    /// a shadow.
    pub cloud: Condition,
    /// Season shift: vegetation greens turned towards autumn and dry browns by this strength
    /// (per pixel by hue, in patches), stronger than `colour_shift`'s global cast.
    pub season: Condition,
    /// Tallest trees in metres; 0 renders flat ground. Forest (dark, green, textured imagery
    /// or the synthetic forest) gets a canopy of 75-100% of this height, and each canopy
    /// point is seen displaced away from the nadir by its height over the altitude times its
    /// distance (relief displacement), as in a real photo.
    pub canopy_height_m: f64,
    /// Terrain under the flight; `None` (the default): flat ground, the altitudes above it.
    /// With terrain the altitudes (`altitude_m`, `altitude_range_m`) are above the take-off
    /// point, the photos are rendered over the terrain's surface, the `Altitude` column is
    /// above take-off (as a DJI drone reports it) and `True_AGL` holds the height above the
    /// ground under the drone.
    pub terrain: Option<SimTerrain>,
}

/// The terrain of a simulated flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimTerrain {
    /// SRTM `.hgt` or one-band GeoTIFF DEM in any EPSG CRS
    /// ([`wildfix_engine::terrain::Dem`]); a relative path is relative to the working folder.
    pub dem: PathBuf,
    /// Where the drone took off: the altitudes are above the ground there. `None`: at the first
    /// photo's ground point (the first row's `Latitude`/`Longitude`), which is what
    /// `localize --takeoff` then needs.
    #[serde(default)]
    pub takeoff: Option<LatLon>,
}

/// A named set of photos: a [`SimConfig`] to start from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Preset {
    /// [`SimConfig::default`]: near-nadir photos at ~120 m with the reported field of view.
    #[default]
    Easy,
    /// [`SimConfig::hard`]: the hard conditions of issue 9.
    Hard,
}

impl Preset {
    /// Every preset, easy first.
    pub const ALL: &'static [Self] = &[Self::Easy, Self::Hard];

    /// The name on command lines and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Easy => "easy",
            Self::Hard => "hard",
        }
    }

    /// The preset's configuration.
    pub fn config(self) -> SimConfig {
        match self {
            Self::Easy => SimConfig::default(),
            Self::Hard => SimConfig::hard(),
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = EngineError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .iter()
            .copied()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                EngineError::Invalid(format!("unknown simulation preset {s:?} (easy, hard)"))
            })
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A condition some photos have: with probability `chance`, at a strength drawn uniformly
/// from `[max / 2, max]` (so a photo either clearly has it or not at all).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Condition {
    /// Share of photos with the condition, `[0, 1]`.
    pub chance: f64,
    /// Strongest strength, `[0, 1]` (its meaning is the field's).
    pub max: f64,
}

impl Condition {
    /// Whether any photo can have it.
    pub fn enabled(&self) -> bool {
        self.chance > 0.0 && self.max > 0.0
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            count: 100,
            seed: 0,
            width: 640,
            height: 480,
            hfov_deg: 80.0,
            hfov_range_deg: None,
            report_hfov: true,
            altitude_m: 120.0,
            altitude_range_m: None,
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
            min_localizable_share: 0.7,
            haze: Condition::default(),
            cloud: Condition::default(),
            season: Condition::default(),
            canopy_height_m: 0.0,
            terrain: None,
        }
    }
}

impl SimConfig {
    /// The hard set of issue 9: gimbal tilt to 15 deg, a field of view of 65-84 deg that the
    /// metadata does not report, altitude error to 15%, altitudes of 50-600 m, haze, thin
    /// clouds, season shift and 25 m trees with their parallax; otherwise as the default.
    ///
    /// The issue asks for altitudes to 1000 m, but the WildNav map (12 tiles of ~200 x 170
    /// m) is smaller than a 1000 m photo's footprint (~1.7 x 1.3 km), so such photos would
    /// all be unlocalizable; 600 m keeps most photos localizable on it. Set
    /// `altitude_range_m` for a larger map.
    pub fn hard() -> Self {
        Self {
            hfov_range_deg: Some((65.0, 84.0)),
            report_hfov: false,
            altitude_range_m: Some((50.0, 600.0)),
            pitch_jitter_deg: 15.0,
            roll_jitter_deg: 10.0,
            altitude_error_frac: 0.15,
            min_localizable_share: 0.4,
            haze: Condition {
                chance: 0.4,
                max: 0.5,
            },
            cloud: Condition {
                chance: 0.3,
                max: 0.35,
            },
            season: Condition {
                chance: 0.4,
                max: 0.8,
            },
            canopy_height_m: 25.0,
            ..Self::default()
        }
    }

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
        if let Some(range) = self.hfov_range_deg {
            span("hfov_range_deg", range, 10.5, 169.5)?;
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
        if let Some(range) = self.altitude_range_m {
            span("altitude_range_m", range, 1.0, 10_000.0)?;
            if self.track {
                return Err(EngineError::Invalid(
                    "simulation altitude_range_m is for independent photos, not a track".into(),
                ));
            }
        }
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
        within("render_gsd_m", self.render_gsd_m, 0.02, 10.0)?;
        within(
            "min_localizable_share",
            self.min_localizable_share,
            0.25,
            1.0,
        )?;
        for (name, c) in [
            ("haze", self.haze),
            ("cloud", self.cloud),
            ("season", self.season),
        ] {
            within(&format!("{name}.chance"), c.chance, 0.0, 1.0)?;
            within(&format!("{name}.max"), c.max, 0.0, 1.0)?;
        }
        // Trees must stay well below the lowest camera.
        let lowest = self.altitude_range_m.map_or(self.altitude_m, |(lo, _)| lo)
            * (1.0 - self.altitude_jitter_m / self.altitude_m);
        within("canopy_height_m", self.canopy_height_m, 0.0, 0.6 * lowest)
    }

    /// The simulated camera with `hfov_deg` (each photo's own with `hfov_range_deg`).
    pub fn camera(&self) -> Camera {
        Camera {
            width: self.width,
            height: self.height,
            hfov_deg: self.hfov_deg,
        }
    }

    /// The widest field of view a photo can have.
    pub(crate) fn widest_hfov_deg(&self) -> f64 {
        self.hfov_range_deg.map_or(self.hfov_deg, |(_, hi)| hi)
    }

    /// The highest nominal altitude a photo can have.
    pub(crate) fn highest_nominal_m(&self) -> f64 {
        self.altitude_range_m.map_or(self.altitude_m, |(_, hi)| hi)
    }
}
