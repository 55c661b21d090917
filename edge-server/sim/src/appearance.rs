//! How a photo differs from the map imagery: scene colour (season, time of day, white
//! balance), optical blur, sensor noise and JPEG quality.

use image::RgbImage;
use rand::rngs::SmallRng;
use rand::Rng;

use crate::{sym, SimConfig};

/// A photo's photometric difference from the map imagery.
pub(crate) struct Look {
    brightness: f32,
    contrast: f32,
    gamma: f32,
    saturation: f32,
    shift: [f32; 3],
    blur_sigma: f64,
    pub(crate) quality: u8,
}

impl Look {
    pub(crate) fn draw(rng: &mut SmallRng, cfg: &SimConfig) -> Self {
        let gamma_log = (1.0 + cfg.gamma).ln();
        Self {
            brightness: sym(rng, cfg.brightness) as f32,
            contrast: (1.0 + sym(rng, cfg.contrast)) as f32,
            gamma: sym(rng, gamma_log).exp() as f32,
            saturation: (1.0 + sym(rng, cfg.saturation)) as f32,
            shift: std::array::from_fn(|_| sym(rng, cfg.colour_shift) as f32),
            blur_sigma: rng.random_range(cfg.blur_sigma_px.0..=cfg.blur_sigma_px.1),
            quality: rng.random_range(cfg.jpeg_quality.0..=cfg.jpeg_quality.1),
        }
    }

    /// Colour changes (scene), then blur (optics), then noise (sensor).
    pub(crate) fn apply(&self, image: &RgbImage, noise_sigma: f64, rng: &mut SmallRng) -> RgbImage {
        let mut values: Vec<f32> = image
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / 255.0)
            .collect();
        for p in values.chunks_exact_mut(3) {
            let luma = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
            for (v, shift) in p.iter_mut().zip(self.shift) {
                let coloured = luma + self.saturation * (*v - luma) + shift;
                let stretched = (coloured - 0.5) * self.contrast + 0.5 + self.brightness;
                *v = stretched.clamp(0.0, 1.0).powf(self.gamma);
            }
        }
        if self.blur_sigma > 0.05 {
            gaussian_blur(&mut values, image.width() as usize, self.blur_sigma);
        }
        let mut out = image.clone();
        for (o, v) in out.iter_mut().zip(values) {
            let noisy = f64::from(v) * 255.0 + noise_sigma * gaussian(rng);
            *o = noisy.round().clamp(0.0, 255.0) as u8;
        }
        out
    }
}

/// Separable gaussian blur of interleaved RGB values, edges clamped.
fn gaussian_blur(values: &mut [f32], width: usize, sigma: f64) {
    let height = values.len() / (width * 3);
    let radius = (3.0 * sigma).ceil() as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let pass = |src: &[f32], dst: &mut [f32], along_x: bool| {
        for y in 0..height {
            for x in 0..width {
                let mut acc = [0f32; 3];
                for (k, weight) in kernel.iter().enumerate() {
                    let offset = k as isize - radius;
                    let (sx, sy) = if along_x {
                        (
                            (x as isize + offset).clamp(0, width as isize - 1) as usize,
                            y,
                        )
                    } else {
                        (
                            x,
                            (y as isize + offset).clamp(0, height as isize - 1) as usize,
                        )
                    };
                    let i = (sy * width + sx) * 3;
                    for (a, v) in acc.iter_mut().zip(&src[i..i + 3]) {
                        *a += weight * v;
                    }
                }
                let i = (y * width + x) * 3;
                dst[i..i + 3].copy_from_slice(&acc);
            }
        }
    };
    let mut tmp = vec![0f32; values.len()];
    pass(values, &mut tmp, true);
    pass(&tmp, values, false);
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut SmallRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
