//! Drone photos in: decoding at the size matching needs, and normalisation to the map's frame
//! (a north-up nadir view at a map level's ground sampling distance). Reading photo metadata
//! is `wildfix-dataset`'s job.

use std::io::Cursor;

use image::{imageops, DynamicImage, GrayImage, ImageReader, Limits, RgbImage};
use nalgebra::{Matrix3, Point2, Vector3};

use crate::camera::{camera_to_world, Camera, GroundSlope, PhotoPx};
use crate::geometry::Homography;
use wildfix_geo::{Attitude, Degrees, Heading, Metres};

/// Horizontal field of view assumed when neither EXIF nor the user give one: a 24 mm-equivalent
/// lens on a 4:3 sensor, the common wide camera of DJI drones (2 atan(18/24)).
pub const DEFAULT_HFOV_DEG: f64 = 73.7;

/// Largest photo accepted, in pixels (a 64 MP sensor); larger ones are refused from their
/// header, before anything is decoded.
pub const MAX_PHOTO_PIXELS: u64 = 64_000_000;
/// Longest accepted side, pixels.
const MAX_PHOTO_SIDE: u32 = 16_384;
/// Ceiling on the decoders' own allocations: a 64 MP RGB frame and its working buffers.
const MAX_DECODE_BYTES: u64 = 256 << 20;

/// A view is rectified to nadir only while every corner ray stays this close to straight
/// down: beyond it the far side stretches without bound (at the horizon, infinitely).
const MAX_RECTIFIED_OFF_NADIR_DEG: f64 = 70.0;

/// Below this centre scale the photo is first reduced with a proper filter, so the warp
/// itself only resamples at about 1:1 (bilinear alone would alias).
const PREFILTER_BELOW_SCALE: f64 = 0.9;

/// A photo's size in pixels, read from its header without decoding it.
pub fn probe_size(bytes: &[u8]) -> Result<(u32, u32), String> {
    let beyond = |size: &str| {
        format!(
            "{size} is beyond the {} MP / {MAX_PHOTO_SIDE} px accepted",
            MAX_PHOTO_PIXELS / 1_000_000
        )
    };
    let (w, h) = reader(bytes)?.into_dimensions().map_err(|e| match e {
        image::ImageError::Limits(_) => beyond("the image"),
        other => other.to_string(),
    })?;
    if u64::from(w) * u64::from(h) > MAX_PHOTO_PIXELS {
        return Err(beyond(&format!("{w}x{h} pixels")));
    }
    Ok((w, h))
}

/// Decodes image bytes to grayscale, at no less than `fraction` of the full size per side:
/// a JPEG is decoded at 1/2, 1/4 or 1/8 in the DCT when that suffices (the only scales its
/// format offers), anything else whole. Sizes are checked as in [`probe_size`].
pub fn decode_gray(bytes: &[u8], fraction: f64) -> Result<GrayImage, String> {
    probe_size(bytes)?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        if let Some(gray) = decode_jpeg_scaled(bytes, fraction)? {
            return Ok(gray);
        }
    }
    let img = reader(bytes)?.decode().map_err(|e| e.to_string())?;
    Ok(img.to_luma8())
}

/// A reader with the format guessed from the bytes and the size limits applied.
fn reader(bytes: &[u8]) -> Result<ImageReader<Cursor<&[u8]>>, String> {
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?;
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_PHOTO_SIDE);
    limits.max_image_height = Some(MAX_PHOTO_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    Ok(reader)
}

/// A JPEG decoded at reduced size; `None` for layouts left to the general decoder (CMYK,
/// 16-bit), which are decoded whole.
fn decode_jpeg_scaled(bytes: &[u8], fraction: f64) -> Result<Option<GrayImage>, String> {
    let err = |e: jpeg_decoder::Error| e.to_string();
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
    decoder.set_max_decoding_buffer_size(MAX_DECODE_BYTES as usize);
    // The largest request keeps the full size: this reads the header.
    let (w, h) = decoder.scale(u16::MAX, u16::MAX).map_err(err)?;
    let want = |v: u16| (f64::from(v) * fraction.clamp(0.0, 1.0)).ceil().max(1.0) as u16;
    let (w, h) = decoder.scale(want(w), want(h)).map_err(err)?;
    let pixels = decoder.decode().map_err(err)?;
    let (w, h) = (u32::from(w), u32::from(h));
    let n = w as usize * h as usize;
    // The sample layout follows from the length (1 or 3 bytes a pixel).
    Ok(match pixels.len() {
        len if len == n => GrayImage::from_raw(w, h, pixels),
        len if len == 3 * n => {
            RgbImage::from_raw(w, h, pixels).map(|rgb| DynamicImage::ImageRgb8(rgb).to_luma8())
        }
        _ => None,
    })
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

/// How a photo is mapped onto the normalised canvas: north-up by an assumed heading,
/// rectified to a nadir view by the gimbal pitch and roll, at a chosen ground resolution.
/// Cheap to make, so the canvas size can be checked before any pixel is warped.
#[derive(Debug, Clone, Copy)]
pub struct Warp {
    from_photo: Homography,
    size: (u32, u32),
    heading: Heading,
    rectified: bool,
    photo_size: (u32, u32),
    reach_px: f64,
}

impl Warp {
    /// The warp of a photo taken by `camera` with `attitude` (its yaw the heading assumed for
    /// the image top) onto flat ground seen from straight above, `altitude_px` normalised
    /// pixels high: the altitude divided by the normalised ground sampling distance.
    pub fn new(camera: &Camera, attitude: &Attitude, altitude_px: f64) -> Self {
        Self::on_slope(camera, attitude, altitude_px, GroundSlope::LEVEL)
    }

    /// [`Warp::new`] onto ground rising by `slope` from the point below the camera (a terrain
    /// model's), so that the canvas is the map's view of it and an affine model fits.
    pub fn on_slope(
        camera: &Camera,
        attitude: &Attitude,
        altitude_px: f64,
        slope: GroundSlope,
    ) -> Self {
        let nadir = Attitude {
            pitch: Degrees(-90.0),
            roll: Degrees(0.0),
            ..*attitude
        };
        let (attitude, rectified) = if within_rectifiable(camera, attitude) {
            (*attitude, true)
        } else {
            (nadir, false)
        };
        let to_ground = camera.ground_homography_on(&attitude, altitude_px, slope);
        // The canvas is the bounding box of the photo's corners on the ground.
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        let corners = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .map(|(x, y)| to_ground.apply(Point2::new(x, y)).unwrap_or_default());
        let (x0, x1) = span(corners.iter().map(|c| c.x));
        let (y0, y1) = span(corners.iter().map(|c| c.y));
        // The epsilon keeps exact sizes (a right-angle turn) from growing by a pixel.
        let side = |extent: f64| ((extent - 1e-6).ceil().clamp(8.0, f64::from(u32::MAX))) as u32;
        let shift = Matrix3::new(1.0, 0.0, -x0, 0.0, 1.0, -y0, 0.0, 0.0, 1.0);
        let centre = to_ground
            .apply(Point2::new(w / 2.0, h / 2.0))
            .unwrap_or_default();
        let reach_px = corners
            .iter()
            .map(|c| (c - centre).norm())
            .fold(0.0, f64::max);
        Self {
            from_photo: Homography::new(shift * to_ground.matrix()),
            size: (side(x1 - x0), side(y1 - y0)),
            heading: attitude.yaw,
            rectified,
            photo_size: (camera.width, camera.height),
            reach_px,
        }
    }

    /// How far the photo reaches on the ground from where its centre looks, normalised pixels.
    pub fn reach_px(&self) -> f64 {
        self.reach_px
    }

    /// Pixels of the normalised canvas.
    pub fn pixels(&self) -> f64 {
        f64::from(self.size.0) * f64::from(self.size.1)
    }
}

/// A photo warped to the map's frame (see [`Warp`]), so that it differs from the map by little
/// more than a translation.
pub struct NormalisedPhoto {
    /// The normalised grayscale image.
    pub image: GrayImage,
    /// The heading that was assumed for the image top.
    pub heading: Heading,
    /// Whether the pitch and roll were taken out (every corner ray within 70 deg of nadir); a view
    /// too oblique for that is only rotated and scaled, its tilt left to the perspective check.
    pub rectified: bool,
    from_photo: Homography,
    to_photo: Homography,
    photo_size: (u32, u32),
}

impl NormalisedPhoto {
    /// Warps `photo` (of the size the warp was made for) onto its canvas.
    pub fn new(photo: &GrayImage, warp: Warp) -> Self {
        let (w, h) = (f64::from(warp.photo_size.0), f64::from(warp.photo_size.1));
        let to_photo = warp
            .from_photo
            .inverse()
            .expect("a ground view below the horizon is invertible");
        // Reduce first where the photo is much finer than the canvas.
        let centre_scale =
            crate::geometry::shape_at(&warp.from_photo, Point2::new(w / 2.0, h / 2.0)).scale;
        let image = if centre_scale < PREFILTER_BELOW_SCALE {
            let sw = ((w * centre_scale).round() as u32).max(8);
            let sh = ((h * centre_scale).round() as u32).max(8);
            let reduced = imageops::resize(photo, sw, sh, imageops::FilterType::Triangle);
            let to_reduced = Matrix3::new(
                f64::from(sw) / w,
                0.0,
                0.0,
                0.0,
                f64::from(sh) / h,
                0.0,
                0.0,
                0.0,
                1.0,
            );
            warp_image(&reduced, &(to_reduced * to_photo.matrix()), warp.size)
        } else {
            warp_image(photo, to_photo.matrix(), warp.size)
        };
        Self {
            image,
            heading: warp.heading,
            rectified: warp.rectified,
            from_photo: warp.from_photo,
            to_photo,
            photo_size: warp.photo_size,
        }
    }

    /// Photo pixel -> normalised pixel.
    pub fn from_photo(&self) -> &Homography {
        &self.from_photo
    }

    /// Normalised pixel -> photo pixel.
    pub fn to_photo(&self) -> &Homography {
        &self.to_photo
    }

    /// The normalised position of a photo pixel (`None` beyond the horizon).
    pub fn to_normalised(&self, p: PhotoPx) -> Option<Point2<f64>> {
        self.from_photo.apply(Point2::new(p.x, p.y))
    }

    /// True when the normalised point lies on photo content at least `margin` normalised
    /// pixels from the photo's edge (keypoints on the warped border are artefacts).
    pub fn on_photo(&self, p: Point2<f64>, margin: f64) -> bool {
        let (Some(q), Some(r)) = (
            self.to_photo.apply(p),
            self.to_photo.apply(p + nalgebra::Vector2::new(margin, 0.0)),
        ) else {
            return false;
        };
        // The margin in photo pixels where the point is.
        let m = (r - q).norm();
        let (w, h) = (f64::from(self.photo_size.0), f64::from(self.photo_size.1));
        q.x >= m && q.y >= m && q.x <= w - m && q.y <= h - m
    }
}

/// Whether every corner ray of the photo points within [`MAX_RECTIFIED_OFF_NADIR_DEG`] of
/// straight down.
fn within_rectifiable(camera: &Camera, attitude: &Attitude) -> bool {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let to_world = camera_to_world(attitude);
    let min_down = MAX_RECTIFIED_OFF_NADIR_DEG.to_radians().cos();
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .all(|&(x, y)| {
            let ray = to_world * Vector3::new(x - w / 2.0, y - h / 2.0, camera.focal_px());
            -ray.z / ray.norm() >= min_down
        })
}

fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// The canvas filled from `source` through `canvas_to_source`, sampled bilinearly at pixel
/// centres; pixels that see no photo stay 0.
pub(crate) fn warp_image(
    source: &GrayImage,
    canvas_to_source: &Matrix3<f64>,
    (w, h): (u32, u32),
) -> GrayImage {
    let mut out = GrayImage::new(w, h);
    let m = canvas_to_source;
    let sampler = Bilinear::new(source);
    for (y, row) in out.chunks_exact_mut(w.max(1) as usize).enumerate() {
        let cy = y as f64 + 0.5;
        // Along a row the homogeneous coordinates are affine in x: stepped, not recomputed,
        // and divided by once per pixel (the warp took twice as long without).
        let mut nx = m[(0, 0)] * 0.5 + m[(0, 1)] * cy + m[(0, 2)];
        let mut ny = m[(1, 0)] * 0.5 + m[(1, 1)] * cy + m[(1, 2)];
        let mut d = m[(2, 0)] * 0.5 + m[(2, 1)] * cy + m[(2, 2)];
        for px in row {
            if d > 0.0 {
                let r = 1.0 / d;
                if let Some(v) = sampler.at(nx * r, ny * r) {
                    *px = v;
                }
            }
            nx += m[(0, 0)];
            ny += m[(1, 0)];
            d += m[(2, 0)];
        }
    }
    out
}

/// Bilinear samples of an image at continuous coordinates (pixel centres at `i + 0.5`).
struct Bilinear<'a> {
    raw: &'a [u8],
    w: u32,
    h: u32,
}

impl<'a> Bilinear<'a> {
    fn new(img: &'a GrayImage) -> Self {
        let (w, h) = img.dimensions();
        Self {
            raw: img.as_raw(),
            w,
            h,
        }
    }

    /// The sample at (`x`, `y`); `None` outside the image.
    fn at(&self, x: f64, y: f64) -> Option<u8> {
        let (w, h) = (self.w, self.h);
        if !(x >= 0.0 && y >= 0.0 && x <= f64::from(w) && y <= f64::from(h)) {
            return None;
        }
        // Non-negative, so truncation is the floor (`floor` and `round` are library calls on
        // x86-64 without SSE4.1, per pixel).
        let (fx, fy) = ((x - 0.5).max(0.0), (y - 0.5).max(0.0));
        let (xi, yi) = (fx as u32, fy as u32);
        let (ax, ay) = (fx - f64::from(xi), fy - f64::from(yi));
        let (x0, y0) = (xi.min(w - 1), yi.min(h - 1));
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let g = |x: u32, y: u32| f64::from(self.raw[y as usize * w as usize + x as usize]);
        let v = (1.0 - ax) * (1.0 - ay) * g(x0, y0)
            + ax * (1.0 - ay) * g(x1, y0)
            + (1.0 - ax) * ay * g(x0, y1)
            + ax * ay * g(x1, y1);
        Some((v + 0.5) as u8)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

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

    fn vga(hfov_deg: f64) -> Camera {
        Camera {
            width: 640,
            height: 480,
            hfov_deg,
        }
    }

    fn nadir(yaw: f64) -> Attitude {
        Attitude {
            yaw: Heading::from_degrees(yaw).unwrap(),
            pitch: Degrees(-90.0),
            roll: Degrees(0.0),
        }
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
        let camera = Camera {
            width: 100,
            height: 60,
            hfov_deg: 80.0,
        };
        let n = NormalisedPhoto::new(
            &photo,
            Warp::new(&camera, &nadir(90.0), 0.5 * camera.focal_px()),
        );
        assert!(n.rectified);
        assert_eq!(n.image.dimensions(), (30, 50));
        let top_mid = n.to_normalised(PhotoPx { x: 50.0, y: 0.0 }).unwrap();
        assert!(
            (top_mid.x - 30.0).abs() < 1e-6 && (top_mid.y - 25.0).abs() < 1e-6,
            "{top_mid:?}"
        );
        assert!(n.image.get_pixel(28, 25)[0] > 200 && n.image.get_pixel(2, 25)[0] < 50);
        assert!(n.on_photo(Point2::new(15.0, 25.0), 2.0));
        assert!(!n.on_photo(Point2::new(29.5, 25.0), 2.0));
    }

    #[test]
    fn a_tilted_view_warps_back_to_nadir() {
        // Ground: bright 1 m dots on a 10 m grid; the photo is rendered through the camera
        // model, 15 deg forward and 8 deg sideways, heading 30.
        let camera = vga(80.0);
        let attitude = Attitude {
            yaw: Heading::from_degrees(30.0).unwrap(),
            pitch: Degrees(-75.0),
            roll: Degrees(8.0),
        };
        let altitude = Metres(100.0);
        let dot = |e: f64, n: f64| {
            let (de, dn) = (e - (e / 10.0).round() * 10.0, n - (n / 10.0).round() * 10.0);
            de.hypot(dn) < 0.8
        };
        let photo = GrayImage::from_fn(640, 480, |x, y| {
            let px = PhotoPx {
                x: f64::from(x) + 0.5,
                y: f64::from(y) + 0.5,
            };
            let g = camera.pixel_to_ground(px, &attitude, altitude).unwrap();
            Luma([if dot(g.east.0, g.north.0) { 255 } else { 0 }])
        });
        let gsd = 0.25;
        let n = NormalisedPhoto::new(&photo, Warp::new(&camera, &attitude, altitude.0 / gsd));
        assert!(n.rectified);
        let origin = n
            .to_normalised(camera.nadir_pixel(&attitude, altitude).unwrap())
            .unwrap();
        // Each dot in view lands where a nadir view at `gsd` puts it: centroid within a pixel.
        let mut checked = 0;
        for (e, nn) in [
            (0.0, 0.0),
            (20.0, 30.0),
            (-30.0, 40.0),
            (40.0, -10.0),
            (-20.0, -20.0),
        ] {
            let expect = Point2::new(origin.x + e / gsd, origin.y - nn / gsd);
            let (mut sx, mut sy, mut count) = (0.0, 0.0, 0.0);
            for y in (expect.y - 6.0) as u32..(expect.y + 6.0) as u32 {
                for x in (expect.x - 6.0) as u32..(expect.x + 6.0) as u32 {
                    let v = f64::from(n.image.get_pixel(x, y)[0]);
                    sx += v * (f64::from(x) + 0.5);
                    sy += v * (f64::from(y) + 0.5);
                    count += v;
                }
            }
            assert!(count > 0.0, "dot at {e},{nn} not in view");
            let centroid = Point2::new(sx / count, sy / count);
            assert!(
                (centroid - expect).norm() < 1.0,
                "dot at {e},{nn}: {centroid:?} vs {expect:?}"
            );
            checked += 1;
        }
        assert_eq!(checked, 5);
    }

    #[test]
    fn views_near_the_horizon_are_not_rectified() {
        let camera = vga(120.0);
        let attitude = Attitude {
            pitch: Degrees(-65.0),
            ..nadir(0.0)
        };
        assert!(!Warp::new(&camera, &attitude, 400.0).rectified);
    }

    #[test]
    fn corrupt_image_is_an_error() {
        assert!(decode_gray(b"\xff\xd8\xff\xe0 not really a jpeg", 1.0).is_err());
        assert!(probe_size(b"plain text").is_err());
    }

    #[test]
    fn large_jpegs_decode_reduced_and_huge_images_are_refused() {
        let photo = GrayImage::from_fn(1600, 1200, |x, y| Luma([((x ^ y) & 0xff) as u8]));
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode_image(&photo)
            .unwrap();
        assert_eq!(probe_size(&jpeg).unwrap(), (1600, 1200));
        // 1/8 would be 200 px wide, under the 320 asked for: 1/4 is decoded.
        assert_eq!(decode_gray(&jpeg, 0.2).unwrap().dimensions(), (400, 300));
        assert_eq!(decode_gray(&jpeg, 1.0).unwrap().dimensions(), (1600, 1200));

        let wide = GrayImage::new(MAX_PHOTO_SIDE + 1, 4);
        let mut png = Vec::new();
        wide.write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let err = decode_gray(&png, 1.0).unwrap_err();
        assert!(err.contains("beyond"), "{err}");
    }
}
