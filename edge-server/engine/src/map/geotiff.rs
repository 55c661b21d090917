//! GeoTIFF and Cloud-Optimised GeoTIFF orthophotos: the georeference (GeoKeys, tie point and
//! pixel scale or a transformation matrix with rotation terms), no-data (alpha band,
//! `GDAL_NODATA`, or an internal mask), and the overviews, read with the `tiff` crate.
//!
//! The `tiff` crate cannot decode 1-bit transparency masks (GDAL's internal masks, common in
//! COGs), so for a file with one, black (0, 0, 0) pixels are taken as no data: GDAL writes
//! 0 under masked pixels.
//!
//! The GeoKeys are read here rather than with the `geotiff` crate: its 0.1 reads only the
//! first image (no overviews), always decodes the whole raster and panics on sample-type
//! mismatches, where a map source must be read level by level within a memory bound.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use image::{Rgba, RgbaImage};
use serde::{Deserialize, Serialize};
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;
use tiff::ColorType;

use super::crs::Crs;
use super::raster::{GeoTransform, RasterGeoref};
use crate::EngineError;
use wildfix_geo::LatLon;

/// Largest image (full resolution or overview) decoded for one pyramid level.
pub const MAX_RASTER_PIXELS: u64 = 256_000_000;
/// Most images (full resolution, overviews, masks) read from one file.
const MAX_IFDS: usize = 64;
/// GeoKey ids (OGC 19-008r4) and the "user-defined" value.
const GT_MODEL_TYPE: u16 = 1024;
const GT_RASTER_TYPE: u16 = 1025;
const GEOGRAPHIC_TYPE: u16 = 2048;
const PROJECTED_CS_TYPE: u16 = 3072;
const USER_DEFINED: u16 = 32767;
const MODEL_PROJECTED: u16 = 1;
const MODEL_GEOGRAPHIC: u16 = 2;
const RASTER_PIXEL_IS_POINT: u16 = 2;

/// One image of the file: the full-resolution one or an overview.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Overview {
    /// Index of the image in the file.
    pub ifd: usize,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// A GeoTIFF map source: where it is and what its header says (no pixels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeoTiffSource {
    /// The file.
    pub path: PathBuf,
    /// Full-resolution georeference.
    pub georef: RasterGeoref,
    /// The images, full resolution first, then the overviews, finest first.
    pub levels: Vec<Overview>,
    /// Sample value meaning "no data" (`GDAL_NODATA`, or 0 for a file with an internal mask),
    /// when set.
    pub nodata: Option<f64>,
    /// Outline in lat/lon.
    pub footprint: Vec<LatLon>,
}

impl GeoTiffSource {
    /// Reads the header: the georeference, the CRS (by EPSG code) and the overviews.
    pub fn open(path: &Path) -> Result<Self, EngineError> {
        let bad = |why: String| EngineError::Map(format!("{}: {why}", path.display()));
        let mut decoder = decoder(path)?;
        let tiff_err = |e: tiff::TiffError| bad(e.to_string());
        let (width, height) = decoder.dimensions().map_err(tiff_err)?;
        let keys = match decoder
            .find_tag_unsigned_vec::<u16>(Tag::GeoKeyDirectoryTag)
            .map_err(tiff_err)?
        {
            Some(dir) => GeoKeys::parse(&dir).map_err(bad)?,
            None => {
                return Err(bad(
                    "no georeference (no GeoKeyDirectory): not a GeoTIFF; georeference it \
                     first, e.g. with `gdal_translate -a_srs EPSG:... -a_ullr ...`"
                        .into(),
                ))
            }
        };
        let epsg = keys.epsg().map_err(bad)?;
        let crs = Crs::from_epsg(epsg).map_err(|e| bad(e.to_string()))?;
        let mut transform = read_transform(&mut decoder).map_err(bad)?;
        if keys.raster_type == Some(RASTER_PIXEL_IS_POINT) {
            // As GDAL does: the tie point names a pixel's centre, not its corner.
            let c = &mut transform.0;
            c[0] -= 0.5 * (c[1] + c[2]);
            c[3] -= 0.5 * (c[4] + c[5]);
        }
        if transform.inverse().is_none() {
            return Err(bad("singular geotransform (zero pixel size)".into()));
        }
        let nodata = match decoder.find_tag(Tag::GdalNodata).map_err(tiff_err)? {
            Some(v) => {
                let s = v.into_string().map_err(tiff_err)?;
                let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
                Some(
                    s.parse::<f64>()
                        .map_err(|_| bad(format!("GDAL_NODATA {s:?} is not a number")))?,
                )
            }
            None => None,
        };
        let mut levels = vec![Overview {
            ifd: 0,
            width,
            height,
        }];
        let mut ifd = 0;
        let mut masked = false;
        while decoder.more_images() && ifd + 1 < MAX_IFDS {
            decoder.next_image().map_err(tiff_err)?;
            ifd += 1;
            let kind: u32 = decoder
                .find_tag_unsigned(Tag::NewSubfileType)
                .map_err(tiff_err)?
                .unwrap_or(0);
            // Bit 0: reduced resolution; bit 2: a transparency mask.
            masked |= kind & 4 == 4;
            if kind & 1 == 1 && kind & 4 == 0 {
                let (w, h) = decoder.dimensions().map_err(tiff_err)?;
                levels.push(Overview {
                    ifd,
                    width: w,
                    height: h,
                });
            }
        }
        let nodata = nodata.or(masked.then_some(0.0));
        levels[1..].sort_by_key(|o| std::cmp::Reverse(u64::from(o.width) * u64::from(o.height)));
        let georef = RasterGeoref {
            epsg,
            transform,
            width,
            height,
        };
        let footprint = georef.footprint(&crs).map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            path: path.to_path_buf(),
            georef,
            levels,
            nodata,
            footprint,
        })
    }

    /// The pixels at the coarsest image still at least as fine as `gsd_m` metres per pixel
    /// (the full resolution when none is), with alpha 0 where there is no data, and that
    /// image's georeference.
    pub(crate) fn read(
        &self,
        crs: &Crs,
        gsd_m: f64,
    ) -> Result<(RgbaImage, RasterGeoref), EngineError> {
        let bad = |why: String| EngineError::Map(format!("{}: {why}", self.path.display()));
        let full_m = self.georef.pixel_metres(crs)?;
        let level = self
            .levels
            .iter()
            .rev()
            .find(|o| full_m * f64::from(self.georef.width) / f64::from(o.width) <= gsd_m * 1.01)
            .unwrap_or(&self.levels[0]);
        let pixels = u64::from(level.width) * u64::from(level.height);
        if pixels > MAX_RASTER_PIXELS {
            return Err(bad(format!(
                "{}x{} px needed for {gsd_m} m/px, more than {} MP: add overviews \
                 (`gdaladdo`) or split the file",
                level.width,
                level.height,
                MAX_RASTER_PIXELS / 1_000_000
            )));
        }
        let mut decoder = decoder(&self.path)?;
        let tiff_err = |e: tiff::TiffError| bad(e.to_string());
        decoder.seek_to_image(level.ifd).map_err(tiff_err)?;
        let colour = decoder.colortype().map_err(tiff_err)?;
        let data = decoder.read_image().map_err(tiff_err)?;
        let image = to_rgba(level.width, level.height, colour, data, self.nodata).map_err(bad)?;
        let georef = RasterGeoref {
            transform: self.georef.transform.scaled(
                f64::from(self.georef.width) / f64::from(level.width),
                f64::from(self.georef.height) / f64::from(level.height),
            ),
            width: level.width,
            height: level.height,
            ..self.georef.clone()
        };
        Ok((image, georef))
    }
}

impl GeoTiffSource {
    /// The first band of the full-resolution image as numbers (a terrain model), NaN where
    /// it holds the no-data value; at most `max_pixels`.
    pub(crate) fn read_band(&self, max_pixels: u64) -> Result<Vec<f32>, EngineError> {
        let bad = |why: String| EngineError::Map(format!("{}: {why}", self.path.display()));
        let (w, h) = (self.georef.width, self.georef.height);
        if u64::from(w) * u64::from(h) > max_pixels {
            return Err(bad(format!(
                "{w}x{h} posts: more than {} M; crop or resample it (`gdalwarp -te ... -tr ...`)",
                max_pixels / 1_000_000
            )));
        }
        let mut decoder = decoder(&self.path)?;
        let tiff_err = |e: tiff::TiffError| bad(e.to_string());
        let channels = match decoder.colortype().map_err(tiff_err)? {
            ColorType::Gray(_) => 1,
            ColorType::Multiband { num_samples, .. } => usize::from(num_samples),
            other => return Err(bad(format!("{other:?}: a terrain model has one band"))),
        };
        let band = |values: Vec<f32>| -> Vec<f32> {
            values
                .into_iter()
                .step_by(channels)
                .map(|v| {
                    let void = self.nodata.is_some_and(|nd| f64::from(v) == nd);
                    if void || !v.is_finite() {
                        f32::NAN
                    } else {
                        v
                    }
                })
                .collect()
        };
        // f32 holds every 8/16-bit height exactly, and 32-bit ones to a few mm at 10 km.
        Ok(band(match decoder.read_image().map_err(tiff_err)? {
            DecodingResult::U8(v) => v.into_iter().map(f32::from).collect(),
            DecodingResult::U16(v) => v.into_iter().map(f32::from).collect(),
            DecodingResult::I16(v) => v.into_iter().map(f32::from).collect(),
            DecodingResult::I32(v) => v.into_iter().map(|x| x as f32).collect(),
            DecodingResult::F32(v) => v,
            DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
            _ => return Err(bad("unsupported sample type for a terrain model".into())),
        }))
    }
}

/// A decoder with limits sized for [`MAX_RASTER_PIXELS`] of 4 bytes (16-bit RGBA has 8: such
/// an image is refused at half the size).
fn decoder(path: &Path) -> Result<Decoder<BufReader<File>>, EngineError> {
    let file = File::open(path).map_err(|e| EngineError::io(path, e))?;
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (MAX_RASTER_PIXELS * 4) as usize;
    limits.intermediate_buffer_size = 256 * 1024 * 1024;
    Decoder::new(BufReader::new(file))
        .map(|d| d.with_limits(limits))
        .map_err(|e| EngineError::Map(format!("{}: not a readable TIFF: {e}", path.display())))
}

/// The GeoKeys this reader uses.
#[derive(Debug, Default, PartialEq)]
struct GeoKeys {
    model_type: Option<u16>,
    raster_type: Option<u16>,
    geographic: Option<u16>,
    projected: Option<u16>,
}

impl GeoKeys {
    /// Parses the GeoKeyDirectory: a header of 4 shorts, then 4 shorts per key (id, where the
    /// value is, count, value). Only keys stored inline (location 0) are read: the ones used
    /// here always are.
    fn parse(dir: &[u16]) -> Result<Self, String> {
        let count = *dir
            .get(3)
            .ok_or("GeoKeyDirectory shorter than its header")? as usize;
        let entries = dir
            .get(4..4 + 4 * count)
            .ok_or("GeoKeyDirectory shorter than its key count")?;
        let mut keys = Self::default();
        for e in entries.chunks_exact(4) {
            let value = (e[1] == 0).then_some(e[3]);
            match e[0] {
                GT_MODEL_TYPE => keys.model_type = value,
                GT_RASTER_TYPE => keys.raster_type = value,
                GEOGRAPHIC_TYPE => keys.geographic = value,
                PROJECTED_CS_TYPE => keys.projected = value,
                _ => {}
            }
        }
        Ok(keys)
    }

    /// The EPSG code of the CRS; an error for a user-defined or missing one.
    fn epsg(&self) -> Result<u16, String> {
        let user_defined = || {
            "user-defined CRS (no EPSG code): reproject it to an EPSG CRS, e.g. \
             `gdalwarp -t_srs EPSG:32634 in.tif out.tif`"
                .to_string()
        };
        let code = match self.model_type {
            Some(MODEL_PROJECTED) => self.projected,
            Some(MODEL_GEOGRAPHIC) => self.geographic,
            Some(t) => return Err(format!("model type {t} is not projected or geographic")),
            None => self.projected.or(self.geographic),
        };
        match code {
            Some(USER_DEFINED) => Err(user_defined()),
            Some(c) => Ok(c),
            None => Err(format!(
                "no CRS in the GeoKeys ({})",
                if self.model_type.is_some() {
                    "no EPSG code"
                } else {
                    "no model type"
                }
            )),
        }
    }
}

/// The affine geotransform: from ModelTransformation (with rotation terms) or from one tie point
/// and the pixel scale.
fn read_transform(decoder: &mut Decoder<BufReader<File>>) -> Result<GeoTransform, String> {
    let tags = |d: &mut Decoder<BufReader<File>>, t: Tag| {
        d.find_tag(t)
            .map_err(|e| e.to_string())?
            .map(|v| v.into_f64_vec().map_err(|e| e.to_string()))
            .transpose()
    };
    if let Some(m) = tags(decoder, Tag::ModelTransformationTag)? {
        if m.len() != 16 {
            return Err(format!(
                "ModelTransformation has {} values, not 16",
                m.len()
            ));
        }
        return Ok(GeoTransform([m[3], m[0], m[1], m[7], m[4], m[5]]));
    }
    let tie = tags(decoder, Tag::ModelTiepointTag)?;
    let scale = tags(decoder, Tag::ModelPixelScaleTag)?;
    match (tie, scale) {
        (Some(t), Some(s)) if t.len() >= 6 && s.len() >= 2 => {
            if t.len() > 6 {
                return Err(
                    "several tie points (ground control points): warp it to a grid \
                            first, e.g. with `gdalwarp`"
                        .into(),
                );
            }
            let (i, j, x, y) = (t[0], t[1], t[3], t[4]);
            Ok(GeoTransform([
                x - i * s[0],
                s[0],
                0.0,
                y + j * s[1],
                0.0,
                -s[1],
            ]))
        }
        _ => Err(
            "no georeference (neither ModelTransformation nor tie point and pixel scale)".into(),
        ),
    }
}

/// Interleaved samples of the supported layouts to RGBA, alpha 0 where there is no data.
fn to_rgba(
    width: u32,
    height: u32,
    colour: ColorType,
    data: DecodingResult,
    nodata: Option<f64>,
) -> Result<RgbaImage, String> {
    let (channels, alpha) = match colour {
        ColorType::Gray(_) => (1, false),
        ColorType::GrayA(_) => (2, true),
        ColorType::RGB(_) => (3, false),
        ColorType::RGBA(_) => (4, true),
        ColorType::Multiband { num_samples, .. } if num_samples >= 3 => {
            (usize::from(num_samples), false)
        }
        other => {
            return Err(format!(
                "{other:?} imagery is not supported: convert it to RGB, e.g. \
                 `gdal_translate -expand rgb` (palette) or without JPEG YCbCr compression"
            ))
        }
    };
    match data {
        DecodingResult::U8(v) => fill(width, height, &v, channels, alpha, nodata, |s| s),
        DecodingResult::U16(v) => fill(width, height, &v, channels, alpha, nodata, |s| {
            (s >> 8) as u8
        }),
        _ => Err("only 8- and 16-bit unsigned imagery is supported".into()),
    }
}

/// The pixels of interleaved `samples` of `channels` each (the last one alpha when `alpha`),
/// scaled to 8 bits by `to8`; a pixel whose colour samples all equal `nodata` (compared before
/// scaling, as GDAL does) is transparent.
fn fill<T: Copy + Into<f64>>(
    width: u32,
    height: u32,
    samples: &[T],
    channels: usize,
    alpha: bool,
    nodata: Option<f64>,
    to8: impl Fn(T) -> u8,
) -> Result<RgbaImage, String> {
    let n = width as usize * height as usize;
    if samples.len() < n * channels {
        return Err(format!(
            "{} samples for {width}x{height} px of {channels} channels",
            samples.len()
        ));
    }
    let colour_channels = if channels >= 3 { 3 } else { 1 };
    let mut image = RgbaImage::new(width, height);
    for (px, s) in image.pixels_mut().zip(samples.chunks_exact(channels)) {
        let rgb = if colour_channels == 3 {
            [to8(s[0]), to8(s[1]), to8(s[2])]
        } else {
            [to8(s[0]); 3]
        };
        let void = nodata.is_some_and(|nd| s[..colour_channels].iter().all(|&v| v.into() == nd));
        let a = match (void, alpha) {
            (true, _) => 0,
            (false, true) => to8(s[channels - 1]),
            (false, false) => 255,
        };
        *px = Rgba([rgb[0], rgb[1], rgb[2], a]);
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geokeys_give_the_epsg_code_or_a_clear_error() {
        let dir = |keys: &[[u16; 4]]| {
            let mut d = vec![1, 1, 0, keys.len() as u16];
            d.extend(keys.iter().flatten());
            d
        };
        let utm = dir(&[[1024, 0, 1, 1], [1025, 0, 1, 1], [3072, 0, 1, 32634]]);
        assert_eq!(GeoKeys::parse(&utm).unwrap().epsg(), Ok(32634));
        let wgs = dir(&[[1024, 0, 1, 2], [2048, 0, 1, 4326]]);
        assert_eq!(GeoKeys::parse(&wgs).unwrap().epsg(), Ok(4326));
        let user = dir(&[[1024, 0, 1, 1], [3072, 0, 1, 32767]]);
        let err = GeoKeys::parse(&user).unwrap().epsg().unwrap_err();
        assert!(err.contains("user-defined"), "{err}");
        assert!(GeoKeys::parse(&[1, 1, 0, 3, 1024, 0]).is_err());
        assert!(GeoKeys::parse(&dir(&[[1025, 0, 1, 1]]))
            .unwrap()
            .epsg()
            .is_err());
    }

    #[test]
    fn nodata_and_alpha_become_transparent() {
        let rgb = DecodingResult::U8(vec![0, 0, 0, 10, 20, 30]);
        let img = to_rgba(2, 1, ColorType::RGB(8), rgb, Some(0.0)).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0, 0]);
        assert_eq!(img.get_pixel(1, 0).0, [10, 20, 30, 255]);
        let rgba = DecodingResult::U8(vec![1, 2, 3, 0, 4, 5, 6, 255]);
        let img = to_rgba(2, 1, ColorType::RGBA(8), rgba, None).unwrap();
        assert_eq!(img.get_pixel(0, 0)[3], 0);
        assert_eq!(img.get_pixel(1, 0).0, [4, 5, 6, 255]);
        let err = to_rgba(
            1,
            1,
            ColorType::Palette(8),
            DecodingResult::U8(vec![0]),
            None,
        );
        assert!(err.unwrap_err().contains("palette"));
    }
}
