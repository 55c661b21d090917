//! Fixtures of the unit tests: a small synthetic map and a quick configuration.

use std::path::PathBuf;

use image::{Rgb, RgbImage};
use wildfix_engine::map::Map;
use wildfix_geo::Heading;

use crate::SimConfig;

pub(crate) fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wildfix-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Two ~111 m square tiles side by side at 0.5 m/px: a colour gradient (west) and a
/// texture (east).
pub(crate) fn synthetic_map(name: &str) -> Map {
    let (west, east) = synthetic_tiles();
    two_tiles(name, west, east)
}

/// The tiles of [`synthetic_map`].
fn synthetic_tiles() -> (RgbImage, RgbImage) {
    (
        RgbImage::from_fn(222, 222, |x, y| Rgb([x as u8, y as u8, 90])),
        RgbImage::from_fn(222, 222, |x, y| {
            let (fx, fy) = (f64::from(x), f64::from(y));
            Rgb([
                (128.0 + 100.0 * (fx / 7.0).sin()) as u8,
                (128.0 + 100.0 * (fy / 5.0 + fx / 11.0).sin()) as u8,
                if (x / 16 + y / 16) % 2 == 0 { 40 } else { 210 },
            ])
        }),
    )
}

/// A map of two 222 px tiles side by side (west, east), ~111 m square each at 0.5 m/px.
fn two_tiles(name: &str, west: RgbImage, east: RgbImage) -> Map {
    two_tiles_listed(
        name,
        west,
        east,
        "west.png,60.0010,22.0000,60.0000,22.0020\neast.png,60.0010,22.0020,60.0000,22.0040\n",
    )
}

/// [`two_tiles`] with the south-west corner at `(lat, lon)`.
fn two_tiles_at(name: &str, west: RgbImage, east: RgbImage, (lat, lon): (f64, f64)) -> Map {
    let (n, e, ee) = (lat + 0.001, lon + 0.002, lon + 0.004);
    let rows = format!("west.png,{n},{lon},{lat},{e}\neast.png,{n},{e},{lat},{ee}\n");
    two_tiles_listed(name, west, east, &rows)
}

/// The two tiles with their `map.csv` rows.
fn two_tiles_listed(name: &str, west: RgbImage, east: RgbImage, rows: &str) -> Map {
    let d = tmpdir(name);
    west.save(d.join("west.png")).unwrap();
    east.save(d.join("east.png")).unwrap();
    std::fs::write(
        d.join("map.csv"),
        format!("Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long\n{rows}"),
    )
    .unwrap();
    Map::from_csv(&d.join("map.csv")).unwrap()
}

/// [`synthetic_map`] in the middle of the SRTM tile [`slope_hgt`] writes.
pub(crate) fn synthetic_map_on_slope(name: &str) -> Map {
    let (west, east) = synthetic_tiles();
    two_tiles_at(name, west, east, SLOPE_MAP_CORNER)
}

/// South-west corner of [`synthetic_map_on_slope`].
pub(crate) const SLOPE_MAP_CORNER: (f64, f64) = (60.5, 22.5);

/// Height of [`slope_hgt`]'s plane at `p`: rising 4 m per post (~46 m) eastwards and 1 m per
/// post (~93 m) northwards, about 5 deg.
pub(crate) fn slope_height(p: wildfix_geo::LatLon) -> f64 {
    let (row, col) = ((61.0 - p.lat_deg()) * 1200.0, (p.lon_deg() - 22.0) * 1200.0);
    10.0 + 4.0 * col + (1200.0 - row)
}

/// An SRTM tile N60E022 (3 arc-seconds) of [`slope_height`]'s plane.
pub(crate) fn slope_hgt(name: &str) -> PathBuf {
    write_hgt(name, |row, col| Some((10 + 4 * col + (1200 - row)) as i16))
}

/// An SRTM tile N60E022 with `height(row, col)` at each post, `None` for a void.
pub(crate) fn write_hgt(name: &str, height: impl Fn(i32, i32) -> Option<i16>) -> PathBuf {
    let d = tmpdir(name);
    let mut bytes = Vec::with_capacity(1201 * 1201 * 2);
    for r in 0..1201 {
        for c in 0..1201 {
            bytes.extend_from_slice(&height(r, c).unwrap_or(-32768).to_be_bytes());
        }
    }
    let path = d.join("N60E022.hgt");
    std::fs::write(&path, bytes).unwrap();
    path
}

pub(crate) fn small_config() -> SimConfig {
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

pub(crate) fn heading(deg: f64) -> Heading {
    Heading::from_degrees(deg).unwrap()
}

/// Two ~111 m square tiles at 0.5 m/px: summer forest (dark green crowns, textured) west and
/// a flat grey field east.
pub(crate) fn forest_map(name: &str) -> Map {
    two_tiles(
        name,
        RgbImage::from_fn(222, 222, |x, y| {
            // Crowns ~2 m across: a bright top and dark gaps.
            let crown = ((f64::from(x) * 1.3).sin() * (f64::from(y) * 1.1).cos() * 18.0) as i32;
            let c = |v: i32| (v + crown).clamp(0, 255) as u8;
            Rgb([c(46), c(70), c(38)])
        }),
        RgbImage::from_pixel(222, 222, Rgb([140, 140, 140])),
    )
}

/// [`small_config`] without any photometric change, blur or noise: a look that changes
/// nothing unless a condition is switched on.
pub(crate) fn plain_config() -> SimConfig {
    SimConfig {
        brightness: 0.0,
        contrast: 0.0,
        gamma: 0.0,
        saturation: 0.0,
        colour_shift: 0.0,
        blur_sigma_px: (0.0, 0.0),
        noise_sigma: 0.0,
        ..small_config()
    }
}
