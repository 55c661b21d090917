//! Tree canopy heights for relief displacement: forest is read off the imagery (dark, green,
//! textured) and off the synthetic terrain where there is none; each forest cell gets a crown
//! height from value noise.

use wildfix_engine::map::{MapPx, Mosaic};

use crate::terrain::{forest_share, smoothstep, value_noise};

/// Side of a canopy cell in metres: a few crowns, so single dark pixels do not make trees.
const CELL_M: f64 = 4.0;
/// Share of a cell that must be imagery for the imagery to decide it.
const MIN_IMAGERY: f64 = 0.5;
/// Cells each side over which the forest share is averaged: single cells' colour statistics
/// flicker, and a canopy height that jumps between neighbouring cells swirls the texture.
const SMOOTH_CELLS: usize = 2;

/// Mean over [`SMOOTH_CELLS`] each side along one axis of a row-major grid `cols` wide;
/// `stride` 1 runs along rows, `cols` along columns. Edges average the cells there are.
fn box_blur(values: &[f32], cols: usize, stride: usize) -> Vec<f32> {
    let len = if stride == 1 {
        cols
    } else {
        values.len() / cols
    };
    (0..values.len())
        .map(|i| {
            let at = if stride == 1 { i % cols } else { i / cols };
            let (lo, hi) = (
                at.saturating_sub(SMOOTH_CELLS),
                (at + SMOOTH_CELLS).min(len - 1),
            );
            let sum: f32 = (lo..=hi)
                .map(|k| values[i - at * stride + k * stride])
                .sum();
            sum / (hi - lo + 1) as f32
        })
        .collect()
}

/// Canopy height over the mosaic, in cells of [`CELL_M`].
pub(crate) struct Canopy {
    /// Cells per mosaic pixel.
    scale: f64,
    cols: usize,
    rows: usize,
    /// Side of a cell in metres (`CELL_M` rounded to whole mosaic pixels).
    cell_m: f64,
    heights: Vec<f32>,
    tallest: f32,
}

impl Canopy {
    /// Canopy over `mosaic` with trees up to `tallest_m` tall.
    pub(crate) fn new(mosaic: &Mosaic, tallest_m: f64) -> Self {
        let gsd = mosaic.georef.gsd().0;
        let cell_px = (CELL_M / gsd).round().max(1.0) as usize;
        let (w, h) = (
            mosaic.image.width() as usize,
            mosaic.image.height() as usize,
        );
        let (cols, rows) = (w.div_ceil(cell_px), h.div_ceil(cell_px));
        let (pixels, coverage) = (mosaic.image.as_raw(), mosaic.coverage.as_raw());
        let mut canopy = Self {
            scale: 1.0 / cell_px as f64,
            cols,
            rows,
            cell_m: cell_px as f64 * gsd,
            heights: Vec::with_capacity(cols * rows),
            tallest: tallest_m as f32,
        };
        let mut forest = Vec::with_capacity(cols * rows);
        for r in 0..rows {
            for c in 0..cols {
                let (mut n, mut sum, mut sum_sq, mut green) = (0usize, 0f64, 0f64, 0f64);
                for y in r * cell_px..((r + 1) * cell_px).min(h) {
                    for x in c * cell_px..((c + 1) * cell_px).min(w) {
                        let i = y * w + x;
                        if coverage[i] == 0 {
                            continue;
                        }
                        let [red, g, b] = [0, 1, 2].map(|k| f64::from(pixels[i * 3 + k]));
                        let luma = 0.299 * red + 0.587 * g + 0.114 * b;
                        n += 1;
                        sum += luma;
                        sum_sq += luma * luma;
                        green += g - red.max(b);
                    }
                }
                let cells = (cell_px * cell_px) as f64;
                let (x_m, y_m) = canopy.centre(c as i64, r as i64);
                let share = if n as f64 >= MIN_IMAGERY * cells {
                    let n = n as f64;
                    let mean = sum / n;
                    let sd = (sum_sq / n - mean * mean).max(0.0).sqrt();
                    // Forest in summer imagery: dark, not blue or red, crown texture.
                    smoothstep(120.0, 75.0, mean as f32)
                        * smoothstep(-6.0, 4.0, (green / n) as f32)
                        * smoothstep(4.0, 10.0, sd as f32)
                } else {
                    forest_share(x_m, y_m)
                };
                forest.push(share);
            }
        }
        let forest = box_blur(&box_blur(&forest, cols, 1), cols, cols);
        canopy.heights = (0..cols * rows)
            .map(|i| {
                let (x_m, y_m) = canopy.centre((i % cols) as i64, (i / cols) as i64);
                forest[i] * canopy.crown(x_m, y_m)
            })
            .collect();
        canopy
    }

    /// A cell's centre in metres east and south of the mosaic corner (the terrain's frame).
    fn centre(&self, col: i64, row: i64) -> (f64, f64) {
        (
            (col as f64 + 0.5) * self.cell_m,
            (row as f64 + 0.5) * self.cell_m,
        )
    }

    /// Canopy top where trees stand, 75-100% of the tallest. It varies gently, over stands
    /// rather than crowns: the imagery already shows the crowns, and a height that jumps
    /// between neighbouring crowns would swirl their texture.
    fn crown(&self, x_m: f64, y_m: f64) -> f32 {
        self.tallest * (0.75 + 0.25 * value_noise(x_m / 30.0, y_m / 30.0, 7))
    }

    /// Canopy height in metres at a mosaic position (bilinear between cells; the synthetic
    /// forest's beyond the mosaic).
    pub(crate) fn height(&self, p: MapPx) -> f32 {
        let (x, y) = (p.x * self.scale - 0.5, p.y * self.scale - 0.5);
        let (xf, yf) = (x.floor(), y.floor());
        let (fx, fy) = ((x - xf) as f32, (y - yf) as f32);
        let (x0, y0) = (xf as i64, yf as i64);
        let cell = |dx: i64, dy: i64| {
            let (cx, cy) = (x0 + dx, y0 + dy);
            if (0..self.cols as i64).contains(&cx) && (0..self.rows as i64).contains(&cy) {
                self.heights[cy as usize * self.cols + cx as usize]
            } else {
                let (x_m, y_m) = self.centre(cx, cy);
                forest_share(x_m, y_m) * self.crown(x_m, y_m)
            }
        };
        let top = cell(0, 0) + (cell(1, 0) - cell(0, 0)) * fx;
        let bottom = cell(0, 1) + (cell(1, 1) - cell(0, 1)) * fx;
        top + (bottom - top) * fy
    }

    /// Where the ray that meets flat ground at `ground` really ends: on the canopy top above a
    /// point nearer the nadir, by the canopy's height over the `altitude` (relief
    /// displacement solved by two fixed-point steps, enough for trees far below the camera).
    pub(crate) fn seen(&self, nadir: MapPx, ground: MapPx, altitude: f64) -> MapPx {
        let toward = |h: f32| {
            let keep = 1.0 - f64::from(h) / altitude;
            MapPx {
                x: nadir.x + (ground.x - nadir.x) * keep,
                y: nadir.y + (ground.y - nadir.y) * keep,
            }
        };
        let first = toward(self.height(ground));
        toward(self.height(first))
    }
}

#[cfg(test)]
mod tests {
    use wildfix_engine::camera::Camera;
    use wildfix_geo::{Attitude, LatLon, Metres};

    use super::*;
    use crate::ground::{Eye, Ground};
    use crate::render::render_view;
    use crate::test_support::{forest_map, heading};

    #[test]
    fn forest_imagery_gets_trees_and_a_field_none() {
        let mosaic = forest_map("canopy-cells")
            .mosaic(Metres(0.5), |_| {})
            .unwrap();
        let canopy = Canopy::new(&mosaic, 25.0);
        // Forest tile: columns 0-221, field: 222-443 (0.5 m/px).
        for x in [20.0, 100.0, 200.0] {
            let h = canopy.height(MapPx { x, y: 100.0 });
            assert!(
                (0.75 * 25.0 - 0.5..=25.0).contains(&h),
                "forest at {x}: {h} m"
            );
            let field = canopy.height(MapPx {
                x: x + 232.0,
                y: 100.0,
            });
            assert!(field < 0.5, "field at {x}: {field} m");
        }
    }

    #[test]
    fn parallax_moves_canopy_towards_the_nadir_and_not_the_nadir_itself() {
        let map = forest_map("canopy-seen");
        let mosaic = map.mosaic(Metres(0.5), |_| {}).unwrap();
        let canopy = Canopy::new(&mosaic, 25.0);
        let altitude = 100.0;
        let nadir = MapPx { x: 110.0, y: 110.0 };
        assert_eq!(canopy.seen(nadir, nadir, altitude), nadir);
        let ground = MapPx { x: 170.0, y: 30.0 };
        let seen = canopy.seen(nadir, ground, altitude);
        let (gx, gy) = (ground.x - nadir.x, ground.y - nadir.y);
        let (sx, sy) = (seen.x - nadir.x, seen.y - nadir.y);
        // Radial: same direction, nearer by the canopy height over the altitude.
        assert!((gx * sy - gy * sx).abs() < 1e-6);
        let keep = sx / gx;
        let h = f64::from(canopy.height(seen));
        assert!(
            (keep - (1.0 - h / altitude)).abs() < 0.02,
            "{keep} vs {h} m"
        );
        assert!(keep < 1.0 - 0.5 * 25.0 / altitude);
        // No trees on the field: its ground is seen where it is.
        let field = MapPx { x: 400.0, y: 100.0 };
        assert_eq!(canopy.seen(nadir, field, altitude), field);

        // In the photo: the centre pixel is the same with and without trees (up to its
        // sub-samples' own small shift), the forest towards the edges is not.
        let camera = Camera {
            width: 41,
            height: 41,
            hfov_deg: 80.0,
        };
        let pos = LatLon::new(60.0005, 22.0010).unwrap();
        let view = |c: Option<&Canopy>| {
            render_view(
                &mosaic,
                c,
                &Ground::Flat,
                &camera,
                &Attitude::nadir(heading(0.0)),
                &Eye::flat(pos, Metres(60.0)),
            )
        };
        let (flat, trees) = (view(None), view(Some(&canopy)));
        let (a, b) = (flat.get_pixel(20, 20), trees.get_pixel(20, 20));
        assert!(
            a.0.iter().zip(b.0).all(|(a, b)| a.abs_diff(b) <= 2),
            "{a:?} {b:?}"
        );
        let moved = flat
            .pixels()
            .zip(trees.pixels())
            .filter(|(a, b)| a != b)
            .count();
        assert!(moved > 41 * 41 / 2, "{moved} pixels moved");
    }
}
