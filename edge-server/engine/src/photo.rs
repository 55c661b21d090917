//! Drone photos in: decoding, and normalisation to the map's frame (north-up, at the map's
//! ground sampling distance). Reading photo metadata is `wildfix-dataset`'s job.

use std::path::Path;

use image::{imageops, GrayImage, Luma};
use nalgebra::{Matrix3, Point2};

use crate::camera::{Camera, PhotoPx};
use crate::EngineError;
use wildfix_geo::{Attitude, Degrees, Heading, Metres};

/// Horizontal field of view assumed when neither EXIF nor the user give one: a 24 mm-equivalent
/// lens on a 4:3 sensor, the common wide camera of DJI drones (2 atan(18/24)).
pub const DEFAULT_HFOV_DEG: f64 = 73.7;

/// Decodes image bytes to grayscale; `source` names them in the error.
pub fn decode_gray(bytes: &[u8], source: &Path) -> Result<GrayImage, EngineError> {
    let img = image::load_from_memory(bytes).map_err(|e| EngineError::Image {
        path: source.to_path_buf(),
        reason: e.to_string(),
    })?;
    Ok(img.to_luma8())
}

/// What the localizer needs to know about a photo besides its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotoGeometry {
    /// Camera intrinsics (size of the decoded image, field of view).
    pub camera: Camera,
    /// Gimbal attitude; `yaw` is the compass heading, which may be wrong by tens of degrees.
    pub attitude: Attitude,
    /// Altitude above ground.
    pub altitude: Metres,
}

impl PhotoGeometry {
    /// Checks and assembles metadata values. A missing yaw is allowed (`None`: the heading
    /// is searched); altitude and field of view must be sane.
    pub fn new(
        size: (u32, u32),
        hfov_deg: f64,
        altitude: Option<f64>,
        yaw: Option<f64>,
        pitch: Option<f64>,
        roll: Option<f64>,
    ) -> Result<(Self, bool), String> {
        let altitude = altitude.ok_or("altitude missing")?;
        if !(altitude.is_finite() && (5.0..=5000.0).contains(&altitude)) {
            return Err(format!("altitude {altitude} m outside 5..5000 m"));
        }
        if !(hfov_deg.is_finite() && (10.0..=150.0).contains(&hfov_deg)) {
            return Err(format!("field of view {hfov_deg} deg outside 10..150 deg"));
        }
        let pitch = pitch.unwrap_or(-90.0);
        let roll = roll.unwrap_or(0.0);
        // Beyond ~30 deg off nadir the ground is too oblique for a near-similarity match.
        if !(pitch.is_finite()
            && (-120.0..=-60.0).contains(&pitch)
            && roll.is_finite()
            && roll.abs() <= 30.0)
        {
            return Err(format!(
                "gimbal pitch {pitch} / roll {roll} deg too far from nadir"
            ));
        }
        let known_yaw = yaw.and_then(Heading::from_degrees);
        let geometry = Self {
            camera: Camera {
                width: size.0,
                height: size.1,
                hfov_deg,
            },
            attitude: Attitude {
                yaw: known_yaw.unwrap_or_default(),
                pitch: Degrees(pitch),
                roll: Degrees(roll),
            },
            altitude: Metres(altitude),
        };
        Ok((geometry, known_yaw.is_some()))
    }
}

/// A photo rotated north-up by an assumed heading and rescaled to the map's ground sampling
/// distance, so that it differs from the map by little more than a translation.
pub struct NormalisedPhoto {
    /// The normalised grayscale image.
    pub image: GrayImage,
    /// Photo pixel -> normalised pixel (a similarity).
    pub from_photo: Matrix3<f64>,
    /// The heading that was assumed for the image top.
    pub heading: Heading,
    inverse: Matrix3<f64>,
    photo_size: (u32, u32),
}

impl NormalisedPhoto {
    /// Rotates `photo` so north is up assuming its top faces `heading`, and scales it by
    /// `scale` (photo metres per pixel / map metres per pixel).
    pub fn new(photo: &GrayImage, heading: Heading, scale: f64) -> Self {
        let (w, h) = photo.dimensions();
        // Downscale with a proper filter first; the rotation then only resamples at ~1:1.
        let sw = ((f64::from(w) * scale).round() as u32).max(8);
        let sh = ((f64::from(h) * scale).round() as u32).max(8);
        let scaled = imageops::resize(photo, sw, sh, imageops::FilterType::Triangle);
        let (sx, sy) = (f64::from(sw) / f64::from(w), f64::from(sh) / f64::from(h));
        let (sin, cos) = heading.degrees().to_radians().sin_cos();
        // Image top faces `heading`: rotating by +heading (clockwise on screen, y down) puts north up.
        let half_w = f64::from(sw) / 2.0;
        let half_h = f64::from(sh) / 2.0;
        // The epsilon keeps right angles (cos 90 = 6e-17) from growing the canvas by a pixel.
        let out_w = (2.0 * (half_w * cos.abs() + half_h * sin.abs()) - 1e-6).ceil() as u32;
        let out_h = (2.0 * (half_w * sin.abs() + half_h * cos.abs()) - 1e-6).ceil() as u32;
        let rot = Matrix3::new(cos, -sin, 0.0, sin, cos, 0.0, 0.0, 0.0, 1.0);
        let to_centre = Matrix3::new(1.0, 0.0, -half_w, 0.0, 1.0, -half_h, 0.0, 0.0, 1.0);
        let from_centre = Matrix3::new(
            1.0,
            0.0,
            f64::from(out_w) / 2.0,
            0.0,
            1.0,
            f64::from(out_h) / 2.0,
            0.0,
            0.0,
            1.0,
        );
        let scaled_to_out = from_centre * rot * to_centre;
        let out_to_scaled = scaled_to_out.try_inverse().expect("rotation is invertible");
        let mut image = GrayImage::new(out_w, out_h);
        for y in 0..out_h {
            for x in 0..out_w {
                let p = out_to_scaled
                    .transform_point(&Point2::new(f64::from(x) + 0.5, f64::from(y) + 0.5));
                if let Some(v) = bilinear(&scaled, p.x, p.y) {
                    image.put_pixel(x, y, Luma([v]));
                }
            }
        }
        let photo_to_scaled = Matrix3::new(sx, 0.0, 0.0, 0.0, sy, 0.0, 0.0, 0.0, 1.0);
        let from_photo = scaled_to_out * photo_to_scaled;
        let inverse = from_photo.try_inverse().expect("similarity is invertible");
        Self {
            image,
            from_photo,
            heading,
            inverse,
            photo_size: (w, h),
        }
    }

    /// The normalised position of a photo pixel.
    pub fn to_normalised(&self, p: PhotoPx) -> Point2<f64> {
        self.from_photo.transform_point(&Point2::new(p.x, p.y))
    }

    /// True when the normalised point lies on photo content at least `margin` normalised
    /// pixels from the photo's edge (keypoints on the rotated border are artefacts).
    pub fn on_photo(&self, p: Point2<f64>, margin: f64) -> bool {
        let q = self.inverse.transform_point(&p);
        // Normalised pixels are `scale` photo pixels; convert the margin back.
        let m = margin * self.inverse[(0, 0)].hypot(self.inverse[(1, 0)]);
        let (w, h) = (f64::from(self.photo_size.0), f64::from(self.photo_size.1));
        q.x >= m && q.y >= m && q.x <= w - m && q.y <= h - m
    }
}

/// Bilinear sample at continuous coordinates (pixel centres at `i + 0.5`); `None` outside.
fn bilinear(img: &GrayImage, x: f64, y: f64) -> Option<u8> {
    let (w, h) = img.dimensions();
    if x < 0.0 || y < 0.0 || x > f64::from(w) || y > f64::from(h) {
        return None;
    }
    let (fx, fy) = ((x - 0.5).max(0.0), (y - 0.5).max(0.0));
    let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (x0, y0) = (x0.min(w - 1), y0.min(h - 1));
    let (ax, ay) = (fx - fx.floor(), fy - fy.floor());
    let g = |x, y| f64::from(img.get_pixel(x, y)[0]);
    let v = (1.0 - ax) * (1.0 - ay) * g(x0, y0)
        + ax * (1.0 - ay) * g(x1, y0)
        + (1.0 - ax) * ay * g(x0, y1)
        + ax * ay * g(x1, y1);
    Some(v.round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_validation() {
        assert!(
            PhotoGeometry::new((640, 480), 80.0, Some(120.0), Some(10.0), None, None)
                .unwrap()
                .1
        );
        assert!(
            !PhotoGeometry::new((640, 480), 80.0, Some(120.0), None, None, None)
                .unwrap()
                .1
        );
        assert!(PhotoGeometry::new((640, 480), 80.0, None, Some(1.0), None, None).is_err());
        assert!(
            PhotoGeometry::new((640, 480), 80.0, Some(f64::NAN), Some(1.0), None, None).is_err()
        );
        assert!(PhotoGeometry::new((640, 480), 400.0, Some(100.0), Some(1.0), None, None).is_err());
        assert!(
            PhotoGeometry::new((640, 480), 80.0, Some(100.0), Some(1.0), Some(0.0), None).is_err()
        );
    }

    #[test]
    fn normalisation_rotates_north_up_and_scales() {
        // A photo whose top faces east: its top edge content must end up on the east (right).
        let mut photo = GrayImage::new(100, 60);
        for x in 0..100 {
            for y in 0..10 {
                photo.put_pixel(x, y, Luma([255]));
            }
        }
        let n = NormalisedPhoto::new(&photo, Heading::from_degrees(90.0).unwrap(), 0.5);
        assert_eq!(n.image.dimensions(), (30, 50));
        let top_mid = n.to_normalised(PhotoPx { x: 50.0, y: 0.0 });
        assert!(
            (top_mid.x - 30.0).abs() < 1e-6 && (top_mid.y - 25.0).abs() < 1e-6,
            "{top_mid:?}"
        );
        assert!(n.image.get_pixel(28, 25)[0] > 200 && n.image.get_pixel(2, 25)[0] < 50);
        assert!(n.on_photo(Point2::new(15.0, 25.0), 2.0));
        assert!(!n.on_photo(Point2::new(29.5, 25.0), 2.0));
    }

    #[test]
    fn corrupt_image_is_an_error() {
        let err =
            decode_gray(b"\xff\xd8\xff\xe0 not really a jpeg", Path::new("x.jpg")).unwrap_err();
        assert!(matches!(err, EngineError::Image { .. }));
    }
}
