//! Assembling a ready [`Localizer`] from a map path and a choice of method: the one place the
//! command line, the benchmark, the tests and the network service get their engine from.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;

use crate::features::aliked::Aliked;
use crate::features::xfeat::XFeat;
use crate::features::Extractor;
use crate::localizer::{Localizer, LocalizerParams, Terrain};
use crate::map::{Map, MapSpec};
use crate::map_index::{IndexParams, MapIndex};
use crate::matching::lightglue::LightGlue;
use crate::matching::mnn::MutualNearest;
use crate::matching::Matcher;
use crate::method::{DeepFeatures, Method};
use crate::template::TemplateMatching;
use crate::terrain::{AltitudeRef, Dem};
use crate::EngineError;
use wildfix_geo::{LatLon, Metres};

/// Which keypoint extractor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExtractorKind {
    /// XFeat on ONNX Runtime (the CPU default).
    #[default]
    Xfeat,
    /// ALIKED-n16 on ONNX Runtime (slower; a GPU path).
    Aliked,
}

/// Which descriptor matcher.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MatcherKind {
    /// Mutual nearest neighbour (the cheap CPU path).
    #[default]
    Mnn,
    /// MNN to search, then the learned LightGlue matcher of the chosen extractor (LighterGlue
    /// for XFeat) on regions of at most a few thousand map keypoints.
    Lightglue,
}

/// Which registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MethodKind {
    /// Deep local features (default).
    #[default]
    Deep,
    /// Normalised cross-correlation of photo patches (the thesis' template-matching baseline).
    Template,
}

/// `ALL`, `name`, [`fmt::Display`] and [`FromStr`] of a choice, with the lowercase names the
/// command line and configs spell it with.
macro_rules! named_choice {
    ($kind:ident, $what:literal, $($variant:ident => $name:literal),+ $(,)?) => {
        impl $kind {
            /// Every choice, in the order help lists them.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// The name it is spelt with.
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $kind {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl FromStr for $kind {
            type Err = EngineError;

            fn from_str(s: &str) -> Result<Self, EngineError> {
                Self::ALL.iter().copied().find(|k| k.name() == s).ok_or_else(|| {
                    let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
                    EngineError::Invalid(format!(
                        concat!("unknown ", $what, " `{}`, expected one of: {}"),
                        s,
                        names.join(", ")
                    ))
                })
            }
        }
    };
}

named_choice!(ExtractorKind, "extractor", Xfeat => "xfeat", Aliked => "aliked");
named_choice!(MatcherKind, "matcher", Mnn => "mnn", Lightglue => "lightglue");
named_choice!(MethodKind, "method", Deep => "deep", Template => "template");

/// Everything needed to build an engine.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineConfig {
    /// Map sources (features are extracted now) or one cache written by `build-map`.
    pub map: MapSpec,
    /// Registration method.
    pub method: MethodKind,
    /// Extractor for the deep method.
    pub extractor: ExtractorKind,
    /// Matcher for the deep method.
    pub matcher: MatcherKind,
    /// Map resolution and keypoint density when the index is built here.
    pub index: IndexParams,
    /// Keypoints extracted per photo.
    pub max_keypoints: usize,
    /// Map keypoints a photo without a prior is matched against (see
    /// [`LocalizerParams::shortlist_footprints`]).
    pub shortlist_footprints: f64,
    /// The terrain under the photos, when their altitudes are not above the ground.
    pub terrain: Option<TerrainConfig>,
}

/// Where the ground is: a terrain model, what altitudes are relative to and the take-off.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainConfig {
    /// SRTM `.hgt` or GeoTIFF DEM.
    pub dem: PathBuf,
    /// What request altitudes are measured from.
    pub reference: AltitudeRef,
    /// The take-off point's height (for altitudes above take-off).
    pub takeoff: Option<TakeOff>,
}

/// The take-off point's height above mean sea level, or where it was (its height is then
/// read from the terrain model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TakeOff {
    /// Height above mean sea level.
    Msl(Metres),
    /// Position, its ground height from the terrain model.
    At(LatLon),
}

impl TerrainConfig {
    /// Reads the terrain model and resolves the take-off height.
    pub fn load(&self) -> Result<Terrain, EngineError> {
        let dem = Dem::open(&self.dem)?;
        let takeoff_msl = match self.takeoff {
            None => None,
            Some(TakeOff::Msl(h)) => Some(h),
            Some(TakeOff::At(p)) => Some(dem.height(p).ok_or_else(|| {
                EngineError::Invalid(format!(
                    "the take-off point {:.6}, {:.6} is off the terrain model {}",
                    p.lat_deg(),
                    p.lon_deg(),
                    self.dem.display()
                ))
            })?),
        };
        Terrain::new(dem, self.reference, takeoff_msl)
    }
}

impl EngineConfig {
    /// Defaults for one map path (a source or a cache).
    pub fn new(map: impl Into<PathBuf>) -> Self {
        Self::for_map(MapSpec::path(map))
    }

    /// Defaults for a map of one or more sources (or one cache).
    pub fn for_map(map: MapSpec) -> Self {
        Self {
            map,
            method: MethodKind::Deep,
            extractor: ExtractorKind::Xfeat,
            matcher: MatcherKind::Mnn,
            index: IndexParams::default(),
            max_keypoints: 1024,
            shortlist_footprints: LocalizerParams::default().shortlist_footprints,
            terrain: None,
        }
    }
}

/// Loads the extractor's model (verifying its checksum).
pub fn extractor(kind: ExtractorKind) -> Result<Box<dyn Extractor>, EngineError> {
    Ok(match kind {
        ExtractorKind::Xfeat => Box::new(XFeat::load_default()?),
        ExtractorKind::Aliked => Box::new(Aliked::load_default()?),
    })
}

/// The matcher that searches the map: mutual nearest neighbour. Cross-season imagery rarely
/// reaches XFeat's own 0.82 similarity; RANSAC handles the extra outliers of 0.75.
pub fn search_matcher() -> MutualNearest {
    MutualNearest {
        min_similarity: 0.75,
        ..MutualNearest::default()
    }
}

/// The learned matcher for small regions, when asked for.
fn learned_matcher(
    kind: MatcherKind,
    extractor: ExtractorKind,
) -> Result<Option<Box<dyn Matcher>>, EngineError> {
    Ok(match (kind, extractor) {
        (MatcherKind::Mnn, _) => None,
        (MatcherKind::Lightglue, ExtractorKind::Xfeat) => {
            Some(Box::new(LightGlue::load_lighterglue()?))
        }
        (MatcherKind::Lightglue, ExtractorKind::Aliked) => {
            Some(Box::new(LightGlue::load_aliked()?))
        }
    })
}

/// True when `spec` names one file that is not a map source: a cache from `build-map`.
fn is_cache(spec: &MapSpec) -> bool {
    match spec.paths.as_slice() {
        [path] => {
            !path.is_dir()
                && !path.extension().is_some_and(|e| {
                    ["csv", "tif", "tiff", "mbtiles"]
                        .iter()
                        .any(|s| e.eq_ignore_ascii_case(s))
                })
        }
        _ => false,
    }
}

/// Builds the map index of the sources of `spec` with `extractor`, reporting `(done, total)`
/// windows.
pub fn build_index(
    spec: &MapSpec,
    extractor: &dyn Extractor,
    params: IndexParams,
    progress: impl FnMut(usize, usize),
) -> Result<MapIndex, EngineError> {
    let map = Map::open(spec)?;
    MapIndex::build(&map, extractor, params, progress)
}

/// Builds the localizer described by `config`; `progress` reports index building when the
/// map is given by its sources rather than a cache.
pub fn build(
    config: &EngineConfig,
    progress: impl FnMut(usize, usize),
) -> Result<Localizer, EngineError> {
    // Before the index: a wrong terrain option fails at once.
    let terrain = config
        .terrain
        .as_ref()
        .map(TerrainConfig::load)
        .transpose()?;
    if config.shortlist_footprints.is_nan() || config.shortlist_footprints <= 0.0 {
        return Err(EngineError::Invalid(format!(
            "the shortlist must hold a positive number of photo footprints, got {}",
            config.shortlist_footprints
        )));
    }
    let extractor = extractor(config.extractor)?;
    let index = if is_cache(&config.map) {
        MapIndex::load(&config.map.paths[0], extractor.model_id())?
    } else {
        build_index(
            &config.map,
            extractor.as_ref(),
            config.index.clone(),
            progress,
        )?
    };
    let index = Arc::new(index);
    let (method, params): (Box<dyn Method>, LocalizerParams) = match config.method {
        MethodKind::Deep => {
            let learned = learned_matcher(config.matcher, config.extractor)?;
            let matcher: Box<dyn Matcher> = Box::new(search_matcher());
            let deep = DeepFeatures::new(
                extractor,
                matcher,
                learned,
                index.clone(),
                config.max_keypoints,
            )?;
            let params = LocalizerParams {
                shortlist_footprints: config.shortlist_footprints,
                ..LocalizerParams::default()
            };
            (Box::new(deep), params)
        }
        MethodKind::Template => {
            let template = TemplateMatching::new(&index.map, index.finest().gsd(), 4.0)?;
            let params = template.params();
            (Box::new(template), params)
        }
    };
    let localizer = Localizer::new(index, method, params);
    Ok(match terrain {
        Some(t) => localizer.with_terrain(t),
        None => localizer,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choices_round_trip_through_their_names() {
        for k in ExtractorKind::ALL {
            assert_eq!(k.to_string().parse::<ExtractorKind>().unwrap(), *k);
        }
        for k in MatcherKind::ALL {
            assert_eq!(k.to_string().parse::<MatcherKind>().unwrap(), *k);
        }
        for k in MethodKind::ALL {
            assert_eq!(k.to_string().parse::<MethodKind>().unwrap(), *k);
        }
        let err = "LightGlue".parse::<MatcherKind>().unwrap_err();
        assert!(err.to_string().contains("mnn, lightglue"), "{err}");
    }
}
