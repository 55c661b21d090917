//! The pinhole camera model shared by the simulator (ground -> pixel) and the pose step
//! (which pixel lies straight below the drone).
//!
//! Conventions. World: local east/north/up with the camera `altitude` metres above flat
//! ground at the origin. Camera: x right and y down in the image, z along the optical axis.
//! Attitude follows DJI gimbal semantics: `yaw` is the absolute heading of the image top,
//! clockwise from north; `pitch` is -90 at nadir and -90 + d tilts the view forward (towards
//! the image top) by d; `roll` positive tilts the view towards the image right.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::geometry::Homography;
use serde::{Deserialize, Serialize};

use wildfix_geo::{Attitude, EastNorth, Metres};

/// A pixel position in a photo as captured (x right, y down, pixel centres at `i + 0.5`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhotoPx {
    /// Column.
    pub x: f64,
    /// Row.
    pub y: f64,
}

/// The ground's rise per metre eastwards and northwards: rays are cast onto the plane through
/// the point below the camera with this slope (terrain under the photo; level without a
/// terrain model).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroundSlope {
    /// Metres up per metre east.
    pub east: f64,
    /// Metres up per metre north.
    pub north: f64,
}

impl GroundSlope {
    /// Level ground.
    pub const LEVEL: Self = Self {
        east: 0.0,
        north: 0.0,
    };
}

/// Intrinsics of an ideal pinhole camera with the principal point at the image centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Horizontal field of view in degrees.
    pub hfov_deg: f64,
}

/// Rotation taking camera-frame vectors to world (east, north, up) vectors for a camera at
/// `attitude`.
pub fn camera_to_world(attitude: &Attitude) -> Rotation3<f64> {
    let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), -attitude.yaw.degrees().to_radians());
    // Columns: camera x = east, y = south, z = down when looking straight down, top to north.
    let base = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    ));
    let tilt =
        Rotation3::from_axis_angle(&Vector3::x_axis(), (attitude.pitch.0 + 90.0).to_radians());
    let roll = Rotation3::from_axis_angle(&Vector3::y_axis(), attitude.roll.0.to_radians());
    yaw * base * tilt * roll
}

impl Camera {
    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        f64::from(self.width) / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// Ground size of one pixel at the image centre for a nadir view from `altitude`.
    pub fn nadir_gsd(&self, altitude: Metres) -> Metres {
        Metres(altitude.0 / self.focal_px())
    }

    /// Where the ray through `px` meets flat ground, relative to the point below the camera;
    /// `None` when the ray does not point below the horizon.
    pub fn pixel_to_ground(
        &self,
        px: PhotoPx,
        attitude: &Attitude,
        altitude: Metres,
    ) -> Option<EastNorth> {
        let f = self.focal_px();
        let ray_cam = Vector3::new(
            px.x - f64::from(self.width) / 2.0,
            px.y - f64::from(self.height) / 2.0,
            f,
        );
        let ray = camera_to_world(attitude) * ray_cam;
        (ray.z < -1e-9).then(|| {
            let t = altitude.0 / -ray.z;
            EastNorth {
                east: Metres(ray.x * t),
                north: Metres(ray.y * t),
            }
        })
    }

    /// The pixel that sees the ground point `ground` (relative to the point below the
    /// camera); `None` when it is behind the camera.
    pub fn ground_to_pixel(
        &self,
        ground: EastNorth,
        attitude: &Attitude,
        altitude: Metres,
    ) -> Option<PhotoPx> {
        let world = Vector3::new(ground.east.0, ground.north.0, -altitude.0);
        let cam = camera_to_world(attitude).inverse() * world;
        (cam.z > 1e-9).then(|| {
            let f = self.focal_px();
            PhotoPx {
                x: f64::from(self.width) / 2.0 + f * cam.x / cam.z,
                y: f64::from(self.height) / 2.0 + f * cam.y / cam.z,
            }
        })
    }

    /// Photo pixel -> point on flat ground in units of `altitude` (x east, y **south**, the
    /// point below the camera at the origin): the ray through the pixel,
    /// `camera_to_world · (u - cx, v - cy, f)`, scaled to meet the ground. The flipped north
    /// makes it a pixel frame like the map's.
    pub fn ground_homography(&self, attitude: &Attitude, altitude: f64) -> Homography {
        self.ground_homography_on(attitude, altitude, GroundSlope::LEVEL)
    }

    /// [`Camera::ground_homography`] onto ground rising by `slope` from the point below the
    /// camera, in horizontal coordinates (a map's): the ray `r` meets the plane
    /// `z = -altitude + slope · (x, y)` at `altitude / (slope · (r.x, r.y) - r.z)` times `r`,
    /// so only the homography's last row changes. Over sloped ground a level plane's view
    /// differs from the map by perspective (the uphill side nearer, larger), which an affine
    /// model cannot take out: the nadir comes out ~0.24 x slope x altitude off downhill.
    pub fn ground_homography_on(
        &self,
        attitude: &Attitude,
        altitude: f64,
        slope: GroundSlope,
    ) -> Homography {
        let intrinsics = Matrix3::new(
            1.0,
            0.0,
            -f64::from(self.width) / 2.0,
            0.0,
            1.0,
            -f64::from(self.height) / 2.0,
            0.0,
            0.0,
            self.focal_px(),
        );
        // (east, north) = altitude · (ray.x, ray.y) / (slope · (ray.x, ray.y) - ray.z).
        let to_ground = Matrix3::new(
            altitude,
            0.0,
            0.0,
            0.0,
            -altitude,
            0.0,
            slope.east,
            slope.north,
            -1.0,
        );
        Homography::new(to_ground * camera_to_world(attitude).matrix() * intrinsics)
    }

    /// The pixel straight below the camera: where the drone itself is in the photo.
    pub fn nadir_pixel(&self, attitude: &Attitude, altitude: Metres) -> Option<PhotoPx> {
        self.ground_to_pixel(EastNorth::default(), attitude, altitude)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;
    use wildfix_geo::{Degrees, Heading};

    const CAM: Camera = Camera {
        width: 800,
        height: 600,
        hfov_deg: 80.0,
    };

    fn att(yaw: f64, pitch: f64, roll: f64) -> Attitude {
        Attitude {
            yaw: Heading::from_degrees(yaw).unwrap(),
            pitch: Degrees(pitch),
            roll: Degrees(roll),
        }
    }

    #[test]
    fn nadir_view_puts_image_top_towards_heading() {
        let h = Metres(100.0);
        // Heading north: the top-centre pixel sees ground to the north.
        let top = CAM
            .pixel_to_ground(PhotoPx { x: 400.0, y: 0.0 }, &att(0.0, -90.0, 0.0), h)
            .unwrap();
        assert!(top.north.0 > 50.0 && top.east.0.abs() < 1e-9);
        // Heading east: the top sees east, the right edge sees south.
        let top = CAM
            .pixel_to_ground(PhotoPx { x: 400.0, y: 0.0 }, &att(90.0, -90.0, 0.0), h)
            .unwrap();
        assert!(top.east.0 > 50.0 && top.north.0.abs() < 1e-9);
        let right = CAM
            .pixel_to_ground(PhotoPx { x: 800.0, y: 300.0 }, &att(90.0, -90.0, 0.0), h)
            .unwrap();
        assert!(right.north.0 < -50.0);
        // Half the image width sees tan(hfov/2) * altitude.
        let edge = CAM
            .pixel_to_ground(PhotoPx { x: 800.0, y: 300.0 }, &att(0.0, -90.0, 0.0), h)
            .unwrap();
        assert!((edge.east.0 - 100.0 * 40f64.to_radians().tan()).abs() < 1e-9);
    }

    #[test]
    fn nadir_pixel_moves_against_tilt() {
        let h = Metres(120.0);
        let centre = CAM.nadir_pixel(&att(30.0, -90.0, 0.0), h).unwrap();
        assert!((centre.x - 400.0).abs() < 1e-9 && (centre.y - 300.0).abs() < 1e-9);
        // Tilted 10 deg forward: the point below the drone is lower in the image by f*tan(10).
        let p = CAM.nadir_pixel(&att(30.0, -80.0, 0.0), h).unwrap();
        assert!(
            (p.y - 300.0 - CAM.focal_px() * 10f64.to_radians().tan()).abs() < 1e-6
                && (p.x - 400.0).abs() < 1e-9
        );
        // Rolled right: the point below is to the left.
        let p = CAM.nadir_pixel(&att(30.0, -90.0, 5.0), h).unwrap();
        assert!(p.x < 400.0);
    }

    #[test]
    fn sloped_ground_homography_ends_rays_on_the_plane() {
        let a = att(237.0, -80.0, 4.0);
        let slope = GroundSlope {
            east: 0.08,
            north: -0.03,
        };
        let h = 120.0;
        let to_ground = CAM.ground_homography_on(&a, h, slope);
        assert_eq!(
            CAM.ground_homography(&a, h).matrix(),
            CAM.ground_homography_on(&a, h, GroundSlope::LEVEL).matrix()
        );
        for (x, y) in [(10.0, 20.0), (400.0, 300.0), (790.0, 590.0), (700.0, 50.0)] {
            let g = to_ground.apply(Point2::new(x, y)).unwrap();
            let (east, north) = (g.x, -g.y);
            // On the plane, and on the pixel's ray: flat ground as far below gives the same point.
            let drop = h - (slope.east * east + slope.north * north);
            let flat = CAM
                .pixel_to_ground(PhotoPx { x, y }, &a, Metres(drop))
                .unwrap();
            assert!(
                (flat.east.0 - east).abs() < 1e-6 && (flat.north.0 - north).abs() < 1e-6,
                "({x}, {y}): {flat:?} vs ({east}, {north})"
            );
        }
        // The point below stays the origin.
        let n = CAM.nadir_pixel(&a, Metres(h)).unwrap();
        let o = to_ground.apply(Point2::new(n.x, n.y)).unwrap();
        assert!(o.x.abs() < 1e-6 && o.y.abs() < 1e-6);
    }

    #[test]
    fn pixel_ground_round_trip_with_tilt() {
        let a = att(237.0, -78.0, 4.0);
        let h = Metres(118.0);
        for (x, y) in [(10.0, 20.0), (400.0, 300.0), (790.0, 590.0)] {
            let g = CAM.pixel_to_ground(PhotoPx { x, y }, &a, h).unwrap();
            let p = CAM.ground_to_pixel(g, &a, h).unwrap();
            assert!((p.x - x).abs() < 1e-6 && (p.y - y).abs() < 1e-6);
        }
        // Above the horizon there is no ground.
        assert!(CAM
            .pixel_to_ground(PhotoPx { x: 400.0, y: 0.0 }, &att(0.0, 0.0, 0.0), h)
            .is_none());
    }
}
