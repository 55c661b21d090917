//! Larger maps for the map-scale benchmark: a WildNav map plus mirrored copies of it laid out
//! beside it. A mirror image is matched by no rotation and scale of the original (a
//! reflection is not a proper transform), so the copies add realistic distractors (the same
//! textures, fields and roads) without a second true place for a photo of the original.

use std::path::{Path, PathBuf};

use image::imageops;
use wildfix_engine::map::{Tile, TileSet};
use wildfix_engine::EngineError;
use wildfix_geo::LatLon;

/// The file a mirrored map's tiles are listed in, in its folder.
pub const MIRRORED_MAP_FILE: &str = "map.csv";

/// Writes a map `copies` times the area of `map` into `out` (tiles and [`MIRRORED_MAP_FILE`])
/// and returns the `map.csv`: the original at the north-west, then the copies row by row,
/// east then south, in a grid about as wide as tall; the odd copies are flipped left-right,
/// the even ones top-bottom (never both: that would be a 180 deg rotation, a proper
/// transform).
pub fn write_mirrored_map(
    map: &TileSet,
    copies: usize,
    out: &Path,
) -> Result<PathBuf, EngineError> {
    if copies == 0 {
        return Err(EngineError::Invalid(
            "a mirrored map needs at least one copy".into(),
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| EngineError::io(out, e))?;
    let (nw, se) = map.bounds();
    let (height, width) = (nw.lat_deg() - se.lat_deg(), se.lon_deg() - nw.lon_deg());
    let cols = (copies as f64).sqrt().ceil() as usize;
    let mut csv =
        String::from("Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long\n");
    for k in 0..copies {
        let (i, j) = (k % cols, k / cols);
        let left_right = k % 2 == 1;
        let (dlat, dlon) = (-(j as f64) * height, i as f64 * width);
        for tile in &map.tiles {
            let (mut north, mut west) = (tile.top_left.lat_deg(), tile.top_left.lon_deg());
            let (mut south, mut east) = (tile.bottom_right.lat_deg(), tile.bottom_right.lon_deg());
            let source = map.tile_path(tile);
            let file = format!(
                "c{k}_{}.png",
                Path::new(&tile.file)
                    .file_stem()
                    .unwrap_or_default()
                    .to_string_lossy()
            );
            let target = out.join(&file);
            let image = image::open(&source)
                .map_err(|e| EngineError::Image {
                    path: source.clone(),
                    reason: e.to_string(),
                })?
                .to_rgb8();
            let image = match k {
                0 => image,
                _ if left_right => {
                    (west, east) = (
                        nw.lon_deg() + se.lon_deg() - east,
                        nw.lon_deg() + se.lon_deg() - west,
                    );
                    imageops::flip_horizontal(&image)
                }
                _ => {
                    (north, south) = (
                        nw.lat_deg() + se.lat_deg() - south,
                        nw.lat_deg() + se.lat_deg() - north,
                    );
                    imageops::flip_vertical(&image)
                }
            };
            image.save(&target).map_err(|e| EngineError::Image {
                path: target.clone(),
                reason: e.to_string(),
            })?;
            let corner = |lat: f64, lon: f64| {
                LatLon::new(lat, lon)
                    .map_err(|e| EngineError::Map(format!("mirrored copy {k}: {e}")))
            };
            let placed = Tile {
                file,
                top_left: corner(north + dlat, west + dlon)?,
                bottom_right: corner(south + dlat, east + dlon)?,
            };
            csv.push_str(&format!(
                "{},{:.9},{:.9},{:.9},{:.9}\n",
                placed.file,
                placed.top_left.lat_deg(),
                placed.top_left.lon_deg(),
                placed.bottom_right.lat_deg(),
                placed.bottom_right.lon_deg()
            ));
        }
    }
    let path = out.join(MIRRORED_MAP_FILE);
    std::fs::write(&path, csv).map_err(|e| EngineError::io(&path, e))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_tile_the_area_beside_the_original_each_mirrored_once() {
        let dir = std::env::temp_dir().join(format!("wildfix-mirror-{}", std::process::id()));
        let src = dir.join("src");
        std::fs::create_dir_all(&src).unwrap();
        // Two tiles side by side, each with a bright pixel at its top-left.
        for name in ["a.png", "b.png"] {
            let mut img = image::RgbImage::new(4, 2);
            img.put_pixel(0, 0, image::Rgb([255, 255, 255]));
            img.save(src.join(name)).unwrap();
        }
        let tile = |file: &str, w: f64, e: f64| Tile {
            file: file.into(),
            top_left: LatLon::new(60.002, w).unwrap(),
            bottom_right: LatLon::new(60.0, e).unwrap(),
        };
        let map = TileSet {
            dir: src,
            tiles: vec![tile("a.png", 22.0, 22.001), tile("b.png", 22.001, 22.004)],
        };
        let csv = write_mirrored_map(&map, 3, &dir.join("x3")).unwrap();
        let big = TileSet::from_csv(&csv).unwrap();
        assert_eq!(big.tiles.len(), 6);
        let (nw, se) = big.bounds();
        // Two copies across, two down (one place empty): twice as wide and as tall.
        assert!((nw.lon_deg() - 22.0).abs() < 1e-9 && (se.lon_deg() - 22.008).abs() < 1e-9);
        assert!((nw.lat_deg() - 60.002).abs() < 1e-9 && (se.lat_deg() - 59.998).abs() < 1e-9);
        // The east copy is flipped left-right: tile a is now at its east end, mirrored.
        let a1 = big.tiles.iter().find(|t| t.file == "c1_a.png").unwrap();
        assert!((a1.top_left.lon_deg() - 22.007).abs() < 1e-9);
        let img = image::open(big.tile_path(a1)).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(3, 0).0, [255, 255, 255]);
        // The south copy is flipped top-bottom.
        let a2 = big.tiles.iter().find(|t| t.file == "c2_a.png").unwrap();
        assert!((a2.top_left.lon_deg() - 22.0).abs() < 1e-9);
        let img = image::open(big.tile_path(a2)).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(0, 1).0, [255, 255, 255]);
        assert!(write_mirrored_map(&map, 0, &dir.join("x0")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
