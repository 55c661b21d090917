//! How a photo differs from the map imagery: the scene (season shift, cloud shadows), the air
//! (haze, thin clouds), the camera's colour (time of day, white balance), optical blur,
//! sensor noise and JPEG quality.

use image::RgbImage;
use rand::rngs::SmallRng;
use rand::Rng;

use crate::config::Condition;
use crate::terrain::{smoothstep, value_noise};
use crate::{sym, Conditions, SimConfig};

/// Colour of the air light haze fades towards, a bright blue-grey.
const AIRLIGHT: [f32; 3] = [0.80, 0.83, 0.88];
/// Colour of thin cloud, lit from above.
const CLOUD: [f32; 3] = [0.93, 0.94, 0.95];
/// Share of the light a full-opacity cloud's shadow takes away.
const CLOUD_SHADOW: f32 = 0.45;
/// The dry, autumn colour vegetation turns to, relative to its luma.
const AUTUMN: [f32; 3] = [1.45, 0.95, 0.45];

/// A photo's photometric difference from the map imagery.
pub(crate) struct Look {
    brightness: f32,
    contrast: f32,
    gamma: f32,
    saturation: f32,
    shift: [f32; 3],
    blur_sigma: f64,
    pub(crate) quality: u8,
    /// Haze's air light share at the nadir, `[0, 1)`.
    haze: f32,
    cloud: Option<Cloud>,
    season: Option<Season>,
}

/// Season shift: its strength, and where its patches lie in the noise field.
struct Season {
    strength: f32,
    origin: (f64, f64),
}

/// Thin clouds over a photo: a value-noise field cut at the quantile that covers `cover`.
struct Cloud {
    cover: f32,
    opacity: f32,
    origin: (f64, f64),
    /// Offset of the shadows on the ground, photo pixels.
    shadow: (f64, f64),
}

impl Cloud {
    /// Cloud density field at photo pixel (`x`, `y`) of a `width`-pixel photo.
    fn density(&self, x: f64, y: f64, width: f64) -> f32 {
        let (u, v) = (x / width + self.origin.0, y / width + self.origin.1);
        0.55 * value_noise(u * 3.0, v * 3.0, 21)
            + 0.3 * value_noise(u * 8.0, v * 8.0, 22)
            + 0.15 * value_noise(u * 20.0, v * 20.0, 23)
    }

    /// Cloud opacity per pixel (row-major) and in the shadow's place, with `cover` of the
    /// pixels under cloud.
    fn masks(&self, width: usize, height: usize) -> (Vec<f32>, Vec<f32>) {
        let w = width as f64;
        let field = |dx: f64, dy: f64| -> Vec<f32> {
            (0..width * height)
                .map(|i| self.density((i % width) as f64 - dx, (i / width) as f64 - dy, w))
                .collect()
        };
        let density = field(0.0, 0.0);
        let mut ranked = density.clone();
        ranked.sort_by(f32::total_cmp);
        let cut = ranked[((1.0 - self.cover) * (ranked.len() - 1) as f32) as usize];
        let alpha = |d: f32| self.opacity * smoothstep(cut, cut + 0.06, d);
        let shadow = field(self.shadow.0, self.shadow.1);
        (
            density.into_iter().map(alpha).collect(),
            shadow.into_iter().map(alpha).collect(),
        )
    }
}

/// A condition's strength for one photo: 0 when it does not have it. Draws nothing when the
/// condition is off, so sets without it stay as they were.
fn draw(rng: &mut SmallRng, c: Condition) -> f64 {
    if c.enabled() && rng.random_bool(c.chance) {
        rng.random_range(c.max / 2.0..=c.max)
    } else {
        0.0
    }
}

/// A random place in the noise field, so photos get different patterns.
fn origin(rng: &mut SmallRng) -> (f64, f64) {
    (rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0))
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
            haze: draw(rng, cfg.haze) as f32,
            cloud: Some(draw(rng, cfg.cloud))
                .filter(|&cover| cover > 0.0)
                .map(|cover| {
                    let angle = rng.random_range(0.0..std::f64::consts::TAU);
                    let reach = rng.random_range(0.03..0.1) * f64::from(cfg.width);
                    Cloud {
                        cover: cover as f32,
                        opacity: rng.random_range(0.45..0.85),
                        origin: origin(rng),
                        shadow: (reach * angle.cos(), reach * angle.sin()),
                    }
                }),
            season: Some(draw(rng, cfg.season))
                .filter(|&strength| strength > 0.0)
                .map(|strength| Season {
                    strength: strength as f32,
                    origin: origin(rng),
                }),
        }
    }

    /// The conditions the photo is rendered with, for its truth columns.
    pub(crate) fn conditions(&self) -> Conditions {
        Conditions {
            haze: f64::from(self.haze),
            cloud: self.cloud.as_ref().map_or(0.0, |c| f64::from(c.cover)),
            season: self.season.as_ref().map_or(0.0, |s| f64::from(s.strength)),
            canopy_parallax: 0.0,
        }
    }

    /// The scene (season, cloud shadows), the air (haze with `slant`, the line of sight's
    /// length over the altitude at a photo pixel; clouds), colour changes (camera), then blur
    /// (optics), then noise (sensor).
    pub(crate) fn apply(
        &self,
        image: &RgbImage,
        noise_sigma: f64,
        slant: impl Fn(u32, u32) -> f32,
        rng: &mut SmallRng,
    ) -> RgbImage {
        let mut values: Vec<f32> = image
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / 255.0)
            .collect();
        self.weather(&mut values, image.width(), slant);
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

impl Look {
    /// Season shift, cloud shadows, haze and clouds on `values` (interleaved RGB in `[0, 1]`).
    fn weather(&self, values: &mut [f32], width: u32, slant: impl Fn(u32, u32) -> f32) {
        let w = width as usize;
        let clouds = self
            .cloud
            .as_ref()
            .map(|c| c.masks(w, values.len() / 3 / w));
        if self.season.is_none() && self.haze == 0.0 && clouds.is_none() {
            return;
        }
        for (i, p) in values.chunks_exact_mut(3).enumerate() {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            if let Some(season) = &self.season {
                // Green pixels (forest, grass, crops) turn, more in some patches than others.
                let green = smoothstep(0.01, 0.06, p[1] - (p[0] + p[2]) / 2.0);
                let (ox, oy) = season.origin;
                let patch = value_noise(f64::from(x) / 60.0 + ox, f64::from(y) / 60.0 + oy, 31);
                let turn = season.strength * green * (0.6 + 0.4 * patch);
                let luma = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
                for (v, a) in p.iter_mut().zip(AUTUMN) {
                    *v += turn * (a * luma - *v);
                }
            }
            if let Some((_, shadow)) = &clouds {
                p.iter_mut()
                    .for_each(|v| *v *= 1.0 - CLOUD_SHADOW * shadow[i]);
            }
            if self.haze > 0.0 {
                // Beer-Lambert: a longer line of sight through the same air lets less through.
                let through = (1.0 - self.haze).powf(slant(x, y));
                for (v, a) in p.iter_mut().zip(AIRLIGHT) {
                    *v = *v * through + a * (1.0 - through);
                }
            }
            if let Some((cloud, _)) = &clouds {
                for (v, c) in p.iter_mut().zip(CLOUD) {
                    *v += cloud[i] * (c - *v);
                }
            }
        }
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

#[cfg(test)]
mod tests {
    use image::{Rgb, RgbImage};
    use rand::SeedableRng;

    use super::*;
    use crate::test_support::plain_config;

    /// Summer-like ground: green vegetation patches on grey-brown, with texture.
    fn scene() -> RgbImage {
        RgbImage::from_fn(96, 72, |x, y| {
            let t = ((f64::from(x) * 0.7).sin() * (f64::from(y) * 0.5).cos() * 30.0) as i32;
            let c = |v: i32| (v + t).clamp(0, 255) as u8;
            if (x / 12 + y / 12) % 2 == 0 {
                Rgb([c(60), c(100), c(50)])
            } else {
                Rgb([c(120), c(115), c(105)])
            }
        })
    }

    /// The scene with a look drawn from `cfg` (nothing else changing), and that look.
    fn looked(cfg: &SimConfig, slant: f32) -> (RgbImage, Look) {
        let mut rng = SmallRng::seed_from_u64(5);
        let look = Look::draw(&mut rng, cfg);
        (look.apply(&scene(), 0.0, |_, _| slant, &mut rng), look)
    }

    fn luma(p: &Rgb<u8>) -> f64 {
        0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])
    }

    fn mean(values: impl Iterator<Item = f64>) -> f64 {
        let v: Vec<f64> = values.collect();
        v.iter().sum::<f64>() / v.len() as f64
    }

    fn luma_sd(img: &RgbImage) -> f64 {
        let m = mean(img.pixels().map(luma));
        mean(img.pixels().map(|p| (luma(p) - m).powi(2))).sqrt()
    }

    fn dark_channel(img: &RgbImage) -> f64 {
        mean(img.pixels().map(|p| f64::from(*p.0.iter().min().unwrap())))
    }

    #[test]
    fn without_conditions_the_plain_look_changes_nothing() {
        let (img, look) = looked(&plain_config(), 1.0);
        assert_eq!(img, scene());
        assert_eq!(look.conditions(), Conditions::default());
    }

    #[test]
    fn haze_raises_the_dark_channel_and_lowers_contrast_more_along_slanted_views() {
        let cfg = SimConfig {
            haze: Condition {
                chance: 1.0,
                max: 0.5,
            },
            ..plain_config()
        };
        let (nadir, look) = looked(&cfg, 1.0);
        let (slanted, _) = looked(&cfg, 2.0);
        let haze = look.conditions().haze;
        assert!((0.25..=0.5).contains(&haze), "{haze}");
        let plain = scene();
        assert!(dark_channel(&nadir) > dark_channel(&plain) + 20.0);
        assert!(luma_sd(&nadir) < luma_sd(&plain) * (1.0 - haze + 0.02));
        assert!(luma_sd(&slanted) < luma_sd(&nadir) * 0.9);
    }

    #[test]
    fn clouds_whiten_their_share_of_the_photo_and_shade_the_ground() {
        let cfg = SimConfig {
            cloud: Condition {
                chance: 1.0,
                max: 0.4,
            },
            ..plain_config()
        };
        let (img, look) = looked(&cfg, 1.0);
        let cover = look.conditions().cloud;
        assert!((0.2..=0.4).contains(&cover), "{cover}");
        let plain = scene();
        let n = f64::from(img.width() * img.height());
        let share = |f: &dyn Fn(f64) -> bool| {
            img.pixels()
                .zip(plain.pixels())
                .filter(|(a, b)| f(luma(a) - luma(b)))
                .count() as f64
                / n
        };
        let whiter = share(&|d| d > 15.0);
        assert!(
            whiter > cover * 0.5 && whiter < cover + 0.05,
            "{whiter} of {cover}"
        );
        assert!(
            share(&|d| d < -5.0) > 0.05,
            "cloud shadows darken the ground"
        );
    }

    #[test]
    fn season_turns_vegetation_brown_and_leaves_grey_ground() {
        let cfg = SimConfig {
            season: Condition {
                chance: 1.0,
                max: 0.8,
            },
            ..plain_config()
        };
        let (img, look) = looked(&cfg, 1.0);
        assert!(look.conditions().season >= 0.4);
        let plain = scene();
        let (mut turned, mut greens, mut grey_moved) = (0, 0, 0);
        for (a, b) in img.pixels().zip(plain.pixels()) {
            if b[1] > b[0].max(b[2]) + 15 {
                greens += 1;
                let red_over_green = |p: &Rgb<u8>| i32::from(p[0]) - i32::from(p[1]);
                turned += usize::from(red_over_green(a) > red_over_green(b) + 20);
            } else if b[0] >= b[1] {
                grey_moved += usize::from(a != b);
            }
        }
        assert!(
            turned * 2 > greens,
            "{turned} of {greens} greens turned towards brown"
        );
        assert_eq!(grey_moved, 0, "not a global cast");
    }
}
