//! The template-matching baseline of the thesis' comparison, behind the same [`Method`] seam
//! as deep features: patches of the normalised photo are located in the map by normalised
//! cross-correlation, and each patch centre becomes one point pair for RANSAC.

use std::time::Instant;

use image::{imageops, GrayImage};
use nalgebra::Point2;

use crate::geometry::PointPair;
use crate::localizer::LocalizerParams;
use crate::map::{Map, Mosaic};
use crate::method::{Correspondences, Method, Scope};
use crate::photo::NormalisedPhoto;
use crate::EngineError;
use wildfix_geo::Metres;

/// Patch grid over the normalised photo's bounding box (patches off the rotated photo are
/// skipped) and patch side in coarse pixels.
const GRID: (u32, u32) = (8, 6);
const PATCH: u32 = 24;
/// Patches flatter than this (grey-level standard deviation) carry no position information.
const MIN_PATCH_STD: f64 = 3.0;

/// Normalised cross-correlation of photo patches against a coarse grayscale mosaic.
pub struct TemplateMatching {
    coarse: GrayImage,
    /// Index pixels per coarse pixel.
    factor: f64,
    integral: Integral,
}

/// Summed-area tables of the image, its square and the coverage mask.
struct Integral {
    w: usize,
    sum: Vec<f64>,
    sq: Vec<f64>,
    holes: Vec<u32>,
}

impl Integral {
    fn new(img: &GrayImage, coverage: &GrayImage) -> Self {
        let (w, h) = (img.width() as usize + 1, img.height() as usize + 1);
        let (mut sum, mut sq, mut holes) = (vec![0.0; w * h], vec![0.0; w * h], vec![0u32; w * h]);
        for y in 1..h {
            for x in 1..w {
                let v = f64::from(img.get_pixel(x as u32 - 1, y as u32 - 1)[0]);
                let hole = u32::from(coverage.get_pixel(x as u32 - 1, y as u32 - 1)[0] == 0);
                let i = y * w + x;
                sum[i] = v + sum[i - 1] + sum[i - w] - sum[i - w - 1];
                sq[i] = v * v + sq[i - 1] + sq[i - w] - sq[i - w - 1];
                holes[i] = hole + holes[i - 1] + holes[i - w] - holes[i - w - 1];
            }
        }
        Self { w, sum, sq, holes }
    }

    fn rect<T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T>>(
        &self,
        t: &[T],
        x: usize,
        y: usize,
        s: usize,
    ) -> T {
        let w = self.w;
        // Added before subtracting so unsigned counts never go below zero midway.
        t[(y + s) * w + x + s] + t[y * w + x] - t[y * w + x + s] - t[(y + s) * w + x]
    }
}

impl TemplateMatching {
    /// Builds the coarse mosaic of `map` at `factor` times the index resolution `index_gsd`.
    pub fn new(map: &Map, index_gsd: Metres, factor: f64) -> Result<Self, EngineError> {
        let mosaic: Mosaic = map.mosaic(Metres(index_gsd.0 * factor), |_| {})?;
        let coarse = mosaic.gray();
        let integral = Integral::new(&coarse, &mosaic.coverage);
        Ok(Self {
            coarse,
            factor,
            integral,
        })
    }

    /// Localizer settings suited to a handful of patch correspondences instead of hundreds.
    pub fn params(&self) -> LocalizerParams {
        let mut p = LocalizerParams {
            min_inliers: 8,
            strong_inliers: 16,
            half_confidence_inliers: 9.0,
            // Its search is already the whole mosaic: a sweep would repeat it.
            sweep_headings: 0,
            sweep_scales: 0,
            ..Default::default()
        };
        p.ransac.min_inliers = 8;
        p.ransac.threshold_px = 1.5 * self.factor;
        p
    }

    /// Best NCC position (top-left, coarse px) and score of `patch` within the search window.
    fn locate(
        &self,
        patch: &GrayImage,
        window: (usize, usize, usize, usize),
    ) -> Option<(usize, usize, f64)> {
        let s = PATCH as usize;
        let n = (s * s) as f64;
        let vals: Vec<f64> = patch.pixels().map(|p| f64::from(p[0])).collect();
        let mean = vals.iter().sum::<f64>() / n;
        let zero_mean: Vec<f64> = vals.iter().map(|v| v - mean).collect();
        let t_norm = zero_mean.iter().map(|v| v * v).sum::<f64>().sqrt();
        let (x0, y0, x1, y1) = window;
        let raw = self.coarse.as_raw();
        let cw = self.coarse.width() as usize;
        let mut best: Option<(usize, usize, f64)> = None;
        for y in y0..y1 {
            for x in x0..x1 {
                if self.integral.rect(&self.integral.holes, x, y, s) > 0 {
                    continue;
                }
                let sum = self.integral.rect(&self.integral.sum, x, y, s);
                let var = self.integral.rect(&self.integral.sq, x, y, s) - sum * sum / n;
                if var <= 1.0 {
                    continue;
                }
                let mut dot = 0.0;
                for r in 0..s {
                    let row = &raw[(y + r) * cw + x..(y + r) * cw + x + s];
                    let t = &zero_mean[r * s..(r + 1) * s];
                    dot += row
                        .iter()
                        .zip(t)
                        .map(|(a, b)| f64::from(*a) * b)
                        .sum::<f64>();
                }
                let ncc = dot / (t_norm * var.sqrt());
                if best.is_none_or(|b| ncc > b.2) {
                    best = Some((x, y, ncc));
                }
            }
        }
        best
    }
}

impl Method for TemplateMatching {
    fn name(&self) -> String {
        "template-ncc".into()
    }

    fn levels(&self) -> usize {
        // Its coarse mosaic is built from the finest level's resolution.
        1
    }

    fn correspond(
        &self,
        photo: &NormalisedPhoto,
        _level: usize,
        scope: Scope,
    ) -> Result<Correspondences, EngineError> {
        let t = Instant::now();
        let f = self.factor;
        let (pw, ph) = photo.image.dimensions();
        let small = imageops::resize(
            &photo.image,
            ((f64::from(pw) / f) as u32).max(PATCH),
            ((f64::from(ph) / f) as u32).max(PATCH),
            imageops::FilterType::Triangle,
        );
        let (cw, ch) = (self.coarse.width() as usize, self.coarse.height() as usize);
        let s = PATCH as usize;
        let window = match scope {
            Scope::Shortlist { .. } | Scope::Sweep { .. } => {
                (0, 0, cw.saturating_sub(s), ch.saturating_sub(s))
            }
            Scope::Region(r) | Scope::Place(r) => {
                let (cx, cy, rr) = (r.centre.x / f, r.centre.y / f, r.radius_px / f);
                let clamp = |v: f64, hi: usize| (v.max(0.0) as usize).min(hi.saturating_sub(s));
                (
                    clamp(cx - rr, cw),
                    clamp(cy - rr, ch),
                    clamp(cx + rr, cw),
                    clamp(cy + rr, ch),
                )
            }
        };
        let mut pairs = Vec::new();
        let mut textured = 0;
        let (sw, sh) = small.dimensions();
        for gy in 0..GRID.1 {
            for gx in 0..GRID.0 {
                let px = (gx + 1) * sw / (GRID.0 + 1);
                let py = (gy + 1) * sh / (GRID.1 + 1);
                let (x0, y0) = (px.saturating_sub(PATCH / 2), py.saturating_sub(PATCH / 2));
                if x0 + PATCH > sw || y0 + PATCH > sh {
                    continue;
                }
                let centre = Point2::new(f64::from(px) * f, f64::from(py) * f);
                let corners_in = [(0, 0), (1, 0), (0, 1), (1, 1)].iter().all(|&(a, b)| {
                    photo.on_photo(
                        Point2::new(f64::from(x0 + a * PATCH) * f, f64::from(y0 + b * PATCH) * f),
                        2.0,
                    )
                });
                if !corners_in {
                    continue;
                }
                let patch = imageops::crop_imm(&small, x0, y0, PATCH, PATCH).to_image();
                let mean =
                    patch.pixels().map(|p| f64::from(p[0])).sum::<f64>() / f64::from(PATCH * PATCH);
                let var = patch
                    .pixels()
                    .map(|p| (f64::from(p[0]) - mean).powi(2))
                    .sum::<f64>()
                    / f64::from(PATCH * PATCH);
                if var.sqrt() < MIN_PATCH_STD {
                    continue;
                }
                textured += 1;
                if let Some((mx, my, score)) = self.locate(&patch, window) {
                    let map = Point2::new(
                        (mx as f64 + f64::from(PATCH) / 2.0) * f,
                        (my as f64 + f64::from(PATCH) / 2.0) * f,
                    );
                    pairs.push(PointPair {
                        photo: centre,
                        map,
                        weight: score.max(0.0),
                    });
                }
            }
        }
        // Template matching has no separate extraction stage; its search is the matching.
        Ok(Correspondences {
            pairs,
            photo_points: textured,
            matching: t.elapsed(),
            ..Correspondences::default()
        })
    }
}
