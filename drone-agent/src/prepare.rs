//! Turning a captured photo into a [`Frame`] on the drone: shrink it to the uplink's byte
//! budget and attach the attitude and altitude it was taken at.

use std::io::Cursor;

use image::codecs::jpeg::JpegEncoder;
use image::{imageops, DynamicImage, GrayImage};
use wildfix_protocol::{
    jpeg, Altitude, AltitudeSource, Attitude, Degrees, DroneId, Frame, Metres, MAX_IMAGE_PIXELS,
    MAX_IMAGE_SIDE, MAX_TIMEOUT_MS,
};

use crate::source::Capture;

/// Default frame budget: ~1.2 Mbit, so a frame a second leaves headroom on a weak 4G uplink.
pub const DEFAULT_MAX_BYTES: usize = 150_000;
/// Compass uncertainty sent with every heading; the engine searches around it (the WildNav
/// thesis measured ~15 deg of compass error).
pub const COMPASS_SIGMA_DEG: f64 = 15.0;
/// Smallest image side worth sending: below this the engine finds too few features.
const MIN_SIDE_PX: u32 = 240;
/// JPEG qualities tried at each size, best first.
const QUALITIES: [u8; 4] = [85, 75, 65, 55];
/// The quality a decoded camera frame is first encoded at (then fitted as any photo).
#[cfg(feature = "autopilot")]
pub(crate) const FIRST_QUALITY: u8 = QUALITIES[0];
/// Size reduction between two attempts.
const SHRINK: f64 = 0.8;

/// A JPEG that fits the budget, with its size in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedJpeg {
    /// The encoded image.
    pub bytes: Vec<u8>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// `bytes` (any format the agent decodes) as a JPEG of at most `max_bytes`: unchanged when it
/// already is a small enough JPEG, else grayscale (the engine matches on luminance only) at the
/// highest quality and size that fit.
///
/// # Errors
/// The reason, when the image cannot be decoded or does not fit even at the smallest size.
pub fn fit_jpeg(bytes: &[u8], max_bytes: usize) -> Result<FittedJpeg, String> {
    if bytes.len() <= max_bytes {
        if let Ok(info) = jpeg::parse_header(bytes) {
            if within_limits(info.width, info.height) {
                return Ok(FittedJpeg {
                    bytes: bytes.to_vec(),
                    width: info.width,
                    height: info.height,
                });
            }
        }
    }
    let gray = image::load_from_memory(bytes)
        .map_err(|e| format!("cannot decode photo: {e}"))?
        .to_luma8();
    let (w, h) = gray.dimensions();
    // Start within the protocol's limits, then shrink until it fits.
    let side_scale = f64::from(MAX_IMAGE_SIDE) / f64::from(w.max(h));
    let area_scale = (MAX_IMAGE_PIXELS as f64 / (f64::from(w) * f64::from(h))).sqrt();
    let mut scale = side_scale.min(area_scale).min(1.0);
    loop {
        let (sw, sh) = (
            (f64::from(w) * scale).round() as u32,
            (f64::from(h) * scale).round() as u32,
        );
        if sw.min(sh) < MIN_SIDE_PX {
            return Err(format!(
                "does not fit in {max_bytes} bytes even at {sw}x{sh} px"
            ));
        }
        let resized = if (sw, sh) == (w, h) {
            gray.clone()
        } else {
            imageops::resize(&gray, sw, sh, imageops::FilterType::Triangle)
        };
        for quality in QUALITIES {
            let encoded = encode_jpeg(&resized, quality)?;
            if encoded.len() <= max_bytes {
                return Ok(FittedJpeg {
                    bytes: encoded,
                    width: sw,
                    height: sh,
                });
            }
        }
        scale *= SHRINK;
    }
}

fn within_limits(width: u32, height: u32) -> bool {
    width <= MAX_IMAGE_SIDE
        && height <= MAX_IMAGE_SIDE
        && u64::from(width) * u64::from(height) <= MAX_IMAGE_PIXELS
}

pub(crate) fn encode_jpeg(image: &GrayImage, quality: u8) -> Result<Vec<u8>, String> {
    let mut out = Cursor::new(Vec::new());
    JpegEncoder::new_with_quality(&mut out, quality)
        .encode_image(&DynamicImage::ImageLuma8(image.clone()))
        .map_err(|e| format!("cannot encode JPEG: {e}"))?;
    Ok(out.into_inner())
}

/// The frame for `capture`: its image fitted to `max_bytes` and its attitude, altitude, field
/// of view and prior.
///
/// # Errors
/// The reason, when the photo has no altitude, the image does not fit or a value is out of the
/// protocol's range (the edge would refuse the frame).
pub fn build_frame(
    capture: &Capture,
    drone_id: &DroneId,
    seq: u64,
    capture_time_us: u64,
    max_bytes: usize,
) -> Result<Frame, String> {
    let meta = &capture.meta;
    let agl = meta.altitude.ok_or("no altitude in the metadata")?;
    let jpeg = fit_jpeg(&capture.jpeg, max_bytes)?;
    let frame = Frame {
        drone_id: drone_id.clone(),
        seq,
        capture_time_us,
        // Both stamped by the link when the frame is sent.
        age_at_send_us: 0,
        timeout_ms: MAX_TIMEOUT_MS,
        width: jpeg.width,
        height: jpeg.height,
        hfov: meta.hfov_deg.map(Degrees),
        attitude: Attitude {
            roll: Degrees(meta.gimbal_roll.unwrap_or(0.0)),
            pitch: Degrees(meta.gimbal_pitch.unwrap_or(-90.0)),
            yaw: meta.gimbal_yaw.map(|y| Degrees(y.rem_euclid(360.0))),
            yaw_sigma: Degrees(COMPASS_SIGMA_DEG),
        },
        altitude: Altitude {
            agl: Metres(agl),
            source: AltitudeSource::Barometric,
        },
        prior: meta.prior,
        jpeg: jpeg.bytes,
    };
    frame.validate().map_err(|e| e.to_string())?;
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;
    use wildfix_dataset::PhotoMeta;

    fn noisy_jpeg(w: u32, h: u32) -> Vec<u8> {
        let img = GrayImage::from_fn(w, h, |x, y| Luma([((x * 7919 + y * 104_729) % 251) as u8]));
        encode_jpeg(&img, 95).unwrap()
    }

    #[test]
    fn shrinks_to_budget_and_keeps_small_jpegs() {
        let big = noisy_jpeg(1600, 1200);
        assert!(big.len() > 150_000);
        let fitted = fit_jpeg(&big, 150_000).unwrap();
        assert!(fitted.bytes.len() <= 150_000);
        let info = jpeg::parse_header(&fitted.bytes).unwrap();
        assert_eq!((info.width, info.height), (fitted.width, fitted.height));
        let small = noisy_jpeg(320, 240);
        assert_eq!(fit_jpeg(&small, 1_000_000).unwrap().bytes, small);
        assert!(fit_jpeg(&big, 100).is_err());
        assert!(fit_jpeg(b"garbage", 1000).is_err());
    }

    #[test]
    fn frame_needs_altitude_and_marks_unknown_heading() {
        let capture = Capture::new(
            PhotoMeta {
                filename: "a.jpg".into(),
                altitude: Some(120.0),
                ..PhotoMeta::default()
            },
            noisy_jpeg(320, 240),
        );
        let id = DroneId::new("d1").unwrap();
        let frame = build_frame(&capture, &id, 3, 1, DEFAULT_MAX_BYTES).unwrap();
        assert_eq!(frame.attitude.yaw, None);
        assert_eq!((frame.width, frame.height), (320, 240));
        let mut no_alt = capture.clone();
        no_alt.meta.altitude = None;
        assert!(build_frame(&no_alt, &id, 3, 1, DEFAULT_MAX_BYTES).is_err());
    }
}
