//! The drone -> edge message: one camera frame with the attitude and altitude
//! it was taken at.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::{check_f64, ProtocolError};
use wildfix_geo::{Degrees, Metres, Prior};

use crate::{jpeg, DroneId};

/// Largest accepted image side, in pixels (by the frame fields and the JPEG header).
pub const MAX_IMAGE_SIDE: u32 = 8192;
/// Largest accepted image area, in pixels: a 40 MP image is ~120 MB decoded as RGB.
pub const MAX_IMAGE_PIXELS: u64 = 40_000_000;
/// Highest accepted altitude above ground, in metres.
pub const MAX_ALTITUDE_AGL_M: f64 = 10_000.0;
/// Largest accepted radius of a position prior, in metres.
pub const MAX_PRIOR_RADIUS_M: f64 = 1_000_000.0;
/// Largest accepted age of a frame when it is sent, in microseconds (an hour); a sender with
/// an older frame says this much (it is stale long before).
pub const MAX_AGE_AT_SEND_US: u32 = 3_600_000_000;
/// Longest answer timeout a frame may state, in milliseconds (a minute).
pub const MAX_TIMEOUT_MS: u32 = 60_000;

/// How the altitude above ground was obtained; decides how much the server trusts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AltitudeSource {
    /// Barometric height above the take-off point (drifts; wrong over sloping terrain).
    Barometric,
    /// Downward rangefinder / lidar: true height above ground, within its range.
    Rangefinder,
    /// GNSS height combined with terrain (only while GNSS is still trusted).
    Gnss,
    /// Derived from a terrain model and another height.
    Map,
    /// Source unknown.
    Unknown,
}

/// Camera orientation when the frame was taken: gimbal angles, DJI semantics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    /// Roll in degrees, in [-180, 180].
    pub roll: Degrees,
    /// Pitch in degrees: 0 = horizon, -90 = straight down (nadir); in [-120, 90]
    /// because some gimbals tilt past nadir.
    pub pitch: Degrees,
    /// Absolute camera heading in degrees clockwise from true north; [-180, 180]
    /// (DJI) and [0, 360] are both accepted. `None`: no usable compass, the edge searches
    /// every heading.
    pub yaw: Option<Degrees>,
    /// One-sigma uncertainty of `yaw` in degrees, in [0, 180]; ignored without a `yaw`.
    pub yaw_sigma: Degrees,
}

impl Attitude {
    /// Check that all angles are finite and in range.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_f64(
            "attitude.roll",
            self.roll.0,
            |v| (-180.0..=180.0).contains(&v),
            "[-180, 180]",
        )?;
        check_f64(
            "attitude.pitch",
            self.pitch.0,
            |v| (-120.0..=90.0).contains(&v),
            "[-120, 90]",
        )?;
        if let Some(yaw) = self.yaw {
            check_f64(
                "attitude.yaw",
                yaw.0,
                |v| (-180.0..=360.0).contains(&v),
                "[-180, 360]",
            )?;
        }
        check_f64(
            "attitude.yaw_sigma",
            self.yaw_sigma.0,
            |v| (0.0..=180.0).contains(&v),
            "[0, 180]",
        )
    }
}

/// Height above ground level and where it came from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Altitude {
    /// Height above ground in metres, in (0, [`MAX_ALTITUDE_AGL_M`]].
    pub agl: Metres,
    /// How `agl` was measured.
    pub source: AltitudeSource,
}

impl Altitude {
    /// Check that the height is finite and in range.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_f64(
            "altitude.agl",
            self.agl.0,
            |v| v > 0.0 && v <= MAX_ALTITUDE_AGL_M,
            "(0, 10000] m",
        )
    }
}

/// Check a position prior's radius (its centre is a valid position by construction).
fn check_prior(prior: &Prior) -> Result<(), ProtocolError> {
    check_f64(
        "prior.radius",
        prior.radius.0,
        |v| v > 0.0 && v <= MAX_PRIOR_RADIUS_M,
        "(0, 1000000] m",
    )
}

/// One camera frame from a drone, sent as a Zenoh query on
/// [`crate::keys::frame`]; the reply carries the [`crate::Fix`].
#[derive(Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Which drone sent it.
    pub drone_id: DroneId,
    /// Per-drone sequence number, echoed in the fix.
    pub seq: u64,
    /// Capture time, microseconds since the Unix epoch (drone clock): the drone's own time
    /// base, consistent per drone (the edge's tracker uses it for velocity), never compared
    /// with the edge's clock.
    pub capture_time_us: u64,
    /// How old the frame was when it was sent, in microseconds, at most
    /// [`MAX_AGE_AT_SEND_US`]: send time minus capture time, both on the drone's clock, so its
    /// offset cancels. The edge judges staleness by its own receive time plus this.
    pub age_at_send_us: u32,
    /// How long the drone waits for this frame's answer after sending it, in milliseconds,
    /// 1..=[`MAX_TIMEOUT_MS`]: its query timeout. The edge stops working on the frame when
    /// the drone will have given up on it.
    pub timeout_ms: u32,
    /// Image width in pixels; must match the JPEG header.
    pub width: u32,
    /// Image height in pixels; must match the JPEG header.
    pub height: u32,
    /// Horizontal field of view of the camera, in (1, 179) degrees; `None` = unknown.
    pub hfov: Option<Degrees>,
    /// Camera attitude at capture.
    pub attitude: Attitude,
    /// Height above ground at capture.
    pub altitude: Altitude,
    /// Optional position prior to narrow the search.
    pub prior: Option<Prior>,
    /// The image, JPEG-encoded. Serialised as bytes rather than a sequence:
    /// postcard then copies it in one go (~8 us instead of ~200 us for 200 KB).
    #[serde(with = "serde_bytes")]
    pub jpeg: Vec<u8>,
}

impl Frame {
    /// Check every field, including the JPEG header against `width`/`height`.
    /// [`crate::encode`] calls this, so a drone cannot send what the edge will refuse.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if let Some(hfov) = self.hfov {
            check_f64("hfov", hfov.0, |v| v > 1.0 && v < 179.0, "(1, 179) degrees")?;
        }
        self.attitude.validate()?;
        self.altitude.validate()?;
        if let Some(prior) = &self.prior {
            check_prior(prior)?;
        }
        if self.age_at_send_us > MAX_AGE_AT_SEND_US {
            return Err(ProtocolError::OutOfRange {
                field: "age_at_send_us",
                value: f64::from(self.age_at_send_us),
                expected: "at most an hour",
            });
        }
        if self.timeout_ms == 0 || self.timeout_ms > MAX_TIMEOUT_MS {
            return Err(ProtocolError::OutOfRange {
                field: "timeout_ms",
                value: f64::from(self.timeout_ms),
                expected: "1 ms to a minute",
            });
        }
        check_image_size(self.width, self.height)?;
        let info = jpeg::parse_header(&self.jpeg)?;
        check_image_size(info.width, info.height)?;
        if (info.width, info.height) != (self.width, self.height) {
            return Err(ProtocolError::DimensionMismatch {
                jpeg_width: info.width,
                jpeg_height: info.height,
                frame_width: self.width,
                frame_height: self.height,
            });
        }
        Ok(())
    }

    /// Focal length in pixels from the horizontal field of view (pinhole model), if known.
    pub fn focal_length_px(&self) -> Option<f64> {
        let hfov = self.hfov?;
        Some(f64::from(self.width) / 2.0 / (hfov.0.to_radians() / 2.0).tan())
    }
}

// Hand-written so logging a frame doesn't dump the whole JPEG.
impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Frame")
            .field("drone_id", &self.drone_id)
            .field("seq", &self.seq)
            .field("capture_time_us", &self.capture_time_us)
            .field("age_at_send_us", &self.age_at_send_us)
            .field("timeout_ms", &self.timeout_ms)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("hfov", &self.hfov)
            .field("attitude", &self.attitude)
            .field("altitude", &self.altitude)
            .field("prior", &self.prior)
            .field("jpeg", &format_args!("<{} bytes>", self.jpeg.len()))
            .finish()
    }
}

/// Refuse images that are empty or too large to decode safely.
fn check_image_size(width: u32, height: u32) -> Result<(), ProtocolError> {
    if width == 0 || height == 0 {
        return Err(ProtocolError::OutOfRange {
            field: "width/height",
            value: 0.0,
            expected: "at least 1 pixel",
        });
    }
    let pixels = u64::from(width) * u64::from(height);
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE || pixels > MAX_IMAGE_PIXELS {
        return Err(ProtocolError::ImageTooLarge {
            width,
            height,
            max_side: MAX_IMAGE_SIDE,
            max_pixels: MAX_IMAGE_PIXELS,
        });
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::jpeg::{testing::jpeg, JpegError};

    /// A valid 640x480 nadir frame.
    pub(crate) fn sample_frame() -> Frame {
        Frame {
            drone_id: DroneId::new("m30t-07").unwrap(),
            seq: 42,
            capture_time_us: 1_700_000_000_000_000,
            age_at_send_us: 35_000,
            timeout_ms: 2000,
            width: 640,
            height: 480,
            hfov: Some(Degrees(84.0)),
            attitude: Attitude {
                roll: Degrees(0.5),
                pitch: Degrees(-90.0),
                yaw: Some(Degrees(-12.3)),
                yaw_sigma: Degrees(5.0),
            },
            altitude: Altitude {
                agl: Metres(120.0),
                source: AltitudeSource::Barometric,
            },
            prior: Some(Prior {
                centre: wildfix_geo::LatLon::new(47.397, 8.545).unwrap(),
                radius: Metres(500.0),
            }),
            jpeg: jpeg(640, 480),
        }
    }

    #[test]
    fn sample_is_valid() {
        sample_frame().validate().unwrap();
    }

    #[test]
    fn rejects_nan_and_out_of_range_attitude() {
        let mut f = sample_frame();
        f.attitude.pitch = Degrees(f64::NAN);
        assert_eq!(
            f.validate(),
            Err(ProtocolError::NotFinite {
                field: "attitude.pitch"
            })
        );
        let mut f = sample_frame();
        f.attitude.roll = Degrees(f64::NEG_INFINITY);
        assert!(matches!(f.validate(), Err(ProtocolError::NotFinite { .. })));
        let mut f = sample_frame();
        f.attitude.yaw = Some(Degrees(361.0));
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::OutOfRange {
                field: "attitude.yaw",
                ..
            })
        ));
        let mut f = sample_frame();
        f.attitude.yaw_sigma = Degrees(-1.0);
        assert!(f.validate().is_err());
    }

    #[test]
    fn rejects_bad_altitude_hfov_and_prior() {
        for agl in [0.0, -5.0, 10_000.1, f64::NAN] {
            let mut f = sample_frame();
            f.altitude.agl = Metres(agl);
            assert!(f.validate().is_err(), "agl {agl}");
        }
        for hfov in [1.0, 179.0, 0.0, f64::INFINITY] {
            let mut f = sample_frame();
            f.hfov = Some(Degrees(hfov));
            assert!(f.validate().is_err(), "hfov {hfov}");
        }
        let mut f = sample_frame();
        f.hfov = None;
        f.prior = None;
        f.altitude.source = AltitudeSource::Unknown;
        f.validate().unwrap();
        let mut f = sample_frame();
        f.prior.as_mut().unwrap().radius = Metres(0.0);
        assert!(f.validate().is_err());
        let mut f = sample_frame();
        f.age_at_send_us = MAX_AGE_AT_SEND_US;
        f.validate().unwrap();
        f.age_at_send_us += 1;
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::OutOfRange {
                field: "age_at_send_us",
                ..
            })
        ));
    }

    #[test]
    fn rejects_bad_jpeg() {
        let mut f = sample_frame();
        f.jpeg = b"\x89PNG\r\n\x1a\n".to_vec();
        assert_eq!(f.validate(), Err(ProtocolError::Jpeg(JpegError::NotJpeg)));
        // JPEG dims can't exceed 65535, so that is the largest bomb a header can claim.
        let mut f = sample_frame();
        f.jpeg = jpeg(65_535, 65_535);
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::ImageTooLarge { width: 65_535, .. })
        ));
        let mut f = sample_frame();
        (f.width, f.height) = (100_000, 100_000);
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::ImageTooLarge { width: 100_000, .. })
        ));
        // Within the side limit but over the pixel limit.
        let mut f = sample_frame();
        (f.width, f.height) = (8192, 8192);
        f.jpeg = jpeg(8192, 8192);
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::ImageTooLarge { .. })
        ));
        let mut f = sample_frame();
        f.jpeg = jpeg(480, 640);
        assert_eq!(
            f.validate(),
            Err(ProtocolError::DimensionMismatch {
                jpeg_width: 480,
                jpeg_height: 640,
                frame_width: 640,
                frame_height: 480
            })
        );
    }

    #[test]
    fn focal_length_from_hfov() {
        let mut f = sample_frame();
        f.hfov = Some(Degrees(90.0));
        assert!((f.focal_length_px().unwrap() - 320.0).abs() < 1e-9);
        f.hfov = None;
        assert_eq!(f.focal_length_px(), None);
    }

    #[test]
    fn debug_does_not_dump_jpeg() {
        let s = format!("{:?}", sample_frame());
        assert!(s.contains("jpeg: <"), "{s}");
        assert!(s.len() < 1000, "{s}");
    }
}
