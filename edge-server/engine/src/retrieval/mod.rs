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

/// Landmarks per word of the landmark vocabulary, about, on the finest level: what one
/// photo keypoint's look-up costs per word it probes.
const LANDMARKS_PER_WORD: usize = 64;
/// Most words of the landmark vocabulary (its training then takes seconds of `build-map`):
/// reached at ~25 km² of a 0.175 m/px finest level; on larger maps a look-up's cost grows
/// with the landmarks per word (4x at 100 km²).
const MAX_VOCABULARY: usize = 4096;

/// Words of the landmark vocabulary for a finest level of `landmarks` landmarks: a power of
/// two, about `LANDMARKS_PER_WORD` landmarks each, within 64..=`MAX_VOCABULARY` (and no
/// more than the landmarks).
pub fn vocabulary_words(landmarks: usize) -> usize {
    (landmarks / LANDMARKS_PER_WORD)
        .next_power_of_two()
        .clamp(64, MAX_VOCABULARY)
        .min(landmarks)
}

/// Dot products one photo keypoint's landmark look-up costs on a finest level of
/// `landmarks` landmarks: one per word to find its nearest, then the landmarks of the words
/// it probes. What grows with the map's area once the vocabulary is at its largest.
pub fn lookup_work(landmarks: usize) -> f64 {
    let words = vocabulary_words(landmarks).max(1) as f64;
    words + cells::PROBES as f64 * landmarks as f64 / words
}

/// The codebook, the landmark vocabulary and each pyramid level's windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Retrieval {
    /// Settings used.
    pub params: RetrievalParams,
    /// VLAD's words, learnt from the finest level's descriptors.
    pub codebook: Codebook,
    /// The words landmarks are filed under, learnt from the finest level's landmarks, more
    /// of them the larger the map, so a look-up costs about the same on any map.
    pub vocabulary: Codebook,
    /// One per pyramid level, finest first.
    pub levels: Vec<CellIndex>,
}

impl Retrieval {
    /// Learns the codebook from the finest level and the vocabulary from its landmarks, and
    /// describes every level's windows; `None` when the map has fewer keypoints than words.
    pub fn build(levels: &[Level], params: RetrievalParams) -> Option<Self> {
        let finest = levels.first()?;
        let features = &finest.features;
        let codebook = Codebook::train(
            &features.descriptors,
            features.dim,
            params.words,
            params.iterations,
        )?;
        let vocabulary = Self::vocabulary(finest, &params)?;
        let cells = levels
            .iter()
            .map(|l| {
                CellIndex::build(
                    &l.features,
                    (l.georef.width, l.georef.height),
                    params.block_px,
                    params.min_window_keypoints,
                    &codebook,
                    &vocabulary,
                )
            })
            .collect();
        Some(Self {
            params,
            codebook,
            vocabulary,
            levels: cells,
        })
    }

    /// The landmark vocabulary of `finest` ([`vocabulary_words`] words).
    fn vocabulary(finest: &Level, params: &RetrievalParams) -> Option<Codebook> {
        let landmarks = CellIndex::landmarks_of(
            &finest.features,
            (finest.georef.width, finest.georef.height),
            params.block_px,
        );
        Codebook::train(
            &cells::descriptors_of(&finest.features, &landmarks),
            finest.features.dim,
            vocabulary_words(landmarks.len()),
            params.iterations,
        )
    }

    /// Whether this index describes `levels` (a cache read back must).
    pub fn fits(&self, levels: &[Level]) -> bool {
        self.codebook.is_sound(MAX_VOCABULARY)
            && self.vocabulary.is_sound(MAX_VOCABULARY)
            && self.levels.len() == levels.len()
            && self
                .levels
                .iter()
                .zip(levels)
                .all(|(c, l)| c.fits(&l.features, &self.codebook, &self.vocabulary))
    }

    /// The shortlist of `query` on level `level` (see [`CellIndex::shortlist`]).
    pub fn shortlist(
        &self,
        level: usize,
        level_features: &Features,
        query: &Features,
        budget: usize,
    ) -> Option<Shortlist> {
        self.levels.get(level)?.shortlist(
            &self.codebook,
            &self.vocabulary,
            level_features,
            query,
            budget,
        )
    }
}
