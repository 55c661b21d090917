//! Descriptor matching: two feature sets in, index pairs out.
//!
//! [`Matcher`] is implemented by mutual nearest neighbour (the cheap CPU path, in
//! [`mnn`]) and by the learned LightGlue-family matchers on ONNX Runtime.

pub mod lightglue;
pub mod mnn;

use crate::features::Features;
use crate::EngineError;

/// One correspondence between keypoint `query` of the first set and `train` of the second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index into the query (photo) features.
    pub query: u32,
    /// Index into the train (map) features.
    pub train: u32,
    /// Matcher confidence in `[0, 1]` (cosine similarity for MNN, match probability for LightGlue).
    pub score: f32,
}

/// Size of the image a feature set was extracted from, `(width, height)` in pixels; learned
/// matchers normalise keypoints by it.
pub type ImageSize = (u32, u32);

/// A descriptor matcher.
pub trait Matcher: Send + Sync {
    /// Short name for reports, e.g. `"mnn"`.
    fn name(&self) -> &'static str;
    /// Matches `query` (from an image of `query_size`) against `train` (of `train_size`).
    fn match_features(
        &self,
        query: &Features,
        query_size: ImageSize,
        train: &Features,
        train_size: ImageSize,
    ) -> Result<Vec<Match>, EngineError>;

    /// Matches `query` against each place of `train` on its own, as
    /// [`Matcher::match_features`] would against that place's rows alone (indices stay
    /// `train`'s): a look-alike elsewhere on the map cannot take a keypoint's nearest
    /// neighbour from the true place. This default matches each place's rows as a set of its
    /// own, at the whole level's `train_size` (the engine sweeps with [`mnn`]'s one pass).
    fn match_places(
        &self,
        query: &Features,
        query_size: ImageSize,
        train: &Features,
        train_size: ImageSize,
        places: &Places,
    ) -> Result<Vec<Vec<Match>>, EngineError> {
        places
            .places
            .iter()
            .map(|groups| {
                let rows: Vec<usize> = (0..train.len())
                    .filter(|&j| places.group_of.get(j).is_some_and(|g| groups.contains(g)))
                    .collect();
                let mut subset = Features::empty(train.dim);
                rows.iter().for_each(|&j| subset.push_from(train, j));
                Ok(self
                    .match_features(query, query_size, &subset, train_size)?
                    .into_iter()
                    .map(|m| Match {
                        train: rows[m.train as usize] as u32,
                        ..m
                    })
                    .collect())
            })
            .collect()
    }
}

/// Train rows in groups (a level's blocks) and places made of groups, which may overlap.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Places {
    /// The group of each train row.
    pub group_of: Vec<u32>,
    /// How many groups there are.
    pub groups: usize,
    /// The groups of each place, each group once.
    pub places: Vec<Vec<u32>>,
}
