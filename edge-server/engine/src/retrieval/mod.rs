//! Retrieval before matching: which parts of the map a photo without a prior may show.
//!
//! Matching a photo's keypoints against every keypoint of a level costs time linear in the
//! map's area (seconds over a few km²). Instead each level's windows carry one VLAD vector
//! ([`vlad`]) of their keypoints, the photo gets one of its own, and the matcher sees only the
//! keypoints of the windows most like it ([`cells`]), a fixed budget whatever the map's size.
//! Built once by `build-map` and kept in the map cache with the keypoints it lists.

pub mod cells;
pub mod vlad;

use serde::{Deserialize, Serialize};

pub use cells::{CellIndex, Shortlist, WindowRect};
pub use vlad::Codebook;

use crate::features::Features;
use crate::map_index::Level;

/// How the retrieval index is built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrievalParams {
    /// Words of the codebook.
    pub words: usize,
    /// k-means rounds learning it.
    pub iterations: usize,
    /// Block side, in the pixels of each level; a window is 2 x 2 blocks, about the
    /// footprint of a photo matched at that level (a 640-px-wide photo is normalised to
    /// 450-900 px).
    pub block_px: u32,
    /// Windows with fewer keypoints (holes, water) are not described.
    pub min_window_keypoints: usize,
}

impl Default for RetrievalParams {
    fn default() -> Self {
        Self {
            words: 64,
            iterations: 12,
            block_px: 320,
            min_window_keypoints: 40,
        }
    }
}

/// The codebook and each pyramid level's windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Retrieval {
    /// Settings used.
    pub params: RetrievalParams,
    /// Words learnt from the finest level's descriptors.
    pub codebook: Codebook,
    /// One per pyramid level, finest first.
    pub levels: Vec<CellIndex>,
}

impl Retrieval {
    /// Learns the codebook from the finest level and describes every level's windows;
    /// `None` when the map has fewer keypoints than words.
    pub fn build(levels: &[Level], params: RetrievalParams) -> Option<Self> {
        let finest = &levels.first()?.features;
        let codebook = Codebook::train(
            &finest.descriptors,
            finest.dim,
            params.words,
            params.iterations,
        )?;
        let cells = levels
            .iter()
            .map(|l| {
                CellIndex::build(
                    &l.features,
                    (l.georef.width, l.georef.height),
                    params.block_px,
                    params.min_window_keypoints,
                    &codebook,
                )
            })
            .collect();
        Some(Self {
            params,
            codebook,
            levels: cells,
        })
    }

    /// Whether this index describes `levels` (a cache read back must).
    pub fn fits(&self, levels: &[Level]) -> bool {
        self.levels.len() == levels.len()
            && self
                .levels
                .iter()
                .zip(levels)
                .all(|(c, l)| c.fits(&l.features, &self.codebook))
    }

    /// The shortlist of `query` on level `level` (see [`CellIndex::shortlist`]).
    pub fn shortlist(
        &self,
        level: usize,
        level_features: &Features,
        query: &Features,
        budget: usize,
    ) -> Option<Shortlist> {
        self.levels
            .get(level)?
            .shortlist(&self.codebook, level_features, query, budget)
    }
}
