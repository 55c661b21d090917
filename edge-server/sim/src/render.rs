//! Perspective rendering: the view a camera above flat ground or terrain (with tree canopy,
//! when asked) has of the map mosaic.

use std::num::NonZeroUsize;

use image::RgbImage;
use wildfix_engine::camera::{Camera, PhotoPx};
use wildfix_engine::map::{MapPx, Mosaic};
use wildfix_geo::Attitude;
use wildfix_geo::EastNorth;

use crate::canopy::Canopy;
use crate::ground::{Eye, Ground};

/// Most sub-samples per photo pixel along each axis.
const MAX_SUPERSAMPLING: u32 = 4;
/// Colour of rays that miss the ground (only with strong tilt and a wide field of view).
const SKY: [f32; 3] = [196.0, 208.0, 222.0];

/// The photo the camera `eye` sees of the mosaic on `ground` (each ray ends where it meets
/// the terrain, see [`Ground::hit`]), without photometric changes. Ground off the imagery is drawn as a synthetic forest/field texture
/// (fixed, so views of it are repeatable) and rays above the horizon as sky. With a `canopy`,
/// each ray shows the canopy top it meets, nearer the nadir than the ground it would meet.
/// When a photo pixel spans more than a mosaic pixel, it averages up to 4x4 sub-samples
/// against aliasing.
pub(crate) fn render_view(
    mosaic: &Mosaic,
    canopy: Option<&Canopy>,
    ground: &Ground,
    camera: &Camera,
    attitude: &Attitude,
    eye: &Eye,
) -> RgbImage {
    let (w, h) = (camera.width, camera.height);
    let mut image = RgbImage::new(w, h);
    if w == 0 || h == 0 {
        return image;
    }
    let n = supersampling(mosaic, ground, camera, attitude, eye);
    let threads = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
    let rows_per_chunk = (h as usize).div_ceil(threads);
    let row_len = w as usize * 3;
    let position = eye.nadir;
    let nadir = mosaic.georef.to_px(position);
    // Trees are displaced by their height over the camera's above the ground the ray meets.
    let seen = |at: MapPx, above: f64| canopy.map_or(at, |c| c.seen(nadir, at, above));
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
                                let colour = ground
                                    .hit(camera, px, attitude, eye)
                                    .and_then(|(g, above)| {
                                        Some((position.moved_by(g).ok()?, above.0))
                                    })
                                    .map_or(SKY, |(p, above)| {
                                        ground_colour(mosaic, seen(mosaic.georef.to_px(p), above))
                                    });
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
fn supersampling(
    mosaic: &Mosaic,
    ground: &Ground,
    camera: &Camera,
    attitude: &Attitude,
    eye: &Eye,
) -> u32 {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let mut widest = 0f64;
    for (x, y) in [
        (0.5, 0.5),
        (w - 0.5, 0.5),
        (0.5, h - 0.5),
        (w - 0.5, h - 0.5),
        (w / 2.0, h / 2.0),
    ] {
        let hit = |dx: f64, dy: f64| {
            let px = PhotoPx {
                x: x + dx,
                y: y + dy,
            };
            ground.hit(camera, px, attitude, eye).map(|(g, _)| g)
        };
        let (Some(a), Some(b), Some(c)) = (hit(0.0, 0.0), hit(1.0, 0.0), hit(0.0, 1.0)) else {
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
        for (a, t) in acc
            .iter_mut()
            .zip(crate::terrain::terrain(p.x * gsd, p.y * gsd))
        {
            *a += missing * t;
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use image::imageops;
    use wildfix_engine::camera::Camera;
    use wildfix_geo::Attitude;
    use wildfix_geo::{EastNorth, LatLon, Metres};

    use super::render_view;
    use crate::ground::{Eye, Ground};
    use crate::test_support::{heading, synthetic_map};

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
        let view = render_view(
            &mosaic,
            None,
            &Ground::Flat,
            &camera,
            &Attitude::nadir(heading(0.0)),
            &Eye::flat(pos, alt),
        );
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
        let view = |deg| {
            render_view(
                &mosaic,
                None,
                &Ground::Flat,
                &camera,
                &Attitude::nadir(heading(deg)),
                &Eye::flat(pos, alt),
            )
        };
        let (north, east) = (view(0.0), view(90.0));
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
}
