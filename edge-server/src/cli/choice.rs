//! Engine and simulator choices on the command line (`--method`, `--extractor`, `--matcher`,
//! `--preset`): the names are the library's, the help shown for each is the CLI's.

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};

use wildfix_engine::engine::{ExtractorKind, MatcherKind, MethodKind};
use wildfix_engine::EngineError;
use wildfix_sim::Preset;

/// A choice: its values, and the name and help of each.
pub trait Choice: Copy + std::str::FromStr<Err = EngineError> + Send + Sync + 'static {
    /// Every value, in the order help lists them.
    const ALL: &'static [Self];
    /// The name on the command line.
    fn name(self) -> &'static str;
    /// One line of help.
    fn help(self) -> &'static str;
}

impl Choice for ExtractorKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Xfeat => "XFeat on ONNX Runtime (the CPU default)",
            Self::Aliked => "ALIKED-n16 on ONNX Runtime (slower; a GPU path)",
        }
    }
}

impl Choice for MatcherKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Mnn => "Mutual nearest neighbour (the cheap CPU path)",
            Self::Lightglue => {
                "MNN to search, then the learned LightGlue matcher of the chosen extractor \
                 (LighterGlue for XFeat) on regions of at most a few thousand map keypoints"
            }
        }
    }
}

impl Choice for MethodKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Deep => "Deep local features (default)",
            Self::Template => {
                "Normalised cross-correlation of photo patches (the thesis' template-matching \
                 baseline)"
            }
        }
    }
}

impl Choice for Preset {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Easy => {
                "Near-nadir photos at ~120 m, field of view in the metadata (the default)"
            }
            Self::Hard => {
                "Tilt to 15 deg, unreported field of view 65-84 deg, 50-600 m, haze, thin \
                 clouds, season shift, 25 m trees with parallax"
            }
        }
    }
}

/// Parses one of `T`'s names; help lists each with its description.
pub fn choice<T: Choice>() -> impl TypedValueParser<Value = T> {
    PossibleValuesParser::new(
        T::ALL
            .iter()
            .map(|&k| PossibleValue::new(Choice::name(k)).help(k.help())),
    )
    .try_map(|s| s.parse::<T>())
}
