//! Running a dataset (WildNav's `photo_metadata.csv` + images) through the localizer, photo by
//! photo, optionally tracking along the sequence.

use std::path::Path;
use std::time::{Duration, Instant};

use wildfix_dataset::{listed_path, PathPolicy, PhotoMeta, ResultRow};
use wildfix_geo::{LatLon, Prior};

use crate::localizer::{Localizer, PhotoRequest};
use crate::outcome::{NoFixReason, Outcome};
use crate::tracking::{Tracker, TrackerParams};

/// How to run a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BatchOptions {
    /// Field of view for every photo, overriding metadata and EXIF.
    pub hfov_deg: Option<f64>,
    /// A prior for every photo (rows may carry their own, which win).
    pub prior: Option<Prior>,
    /// Use the previous fix as the prior for the next photo.
    pub track: bool,
    /// Where the metadata's file names may point (a refused one is a no-fix row).
    pub paths: PathPolicy,
    /// Time budget of each photo from its start; `None`: no limit.
    pub deadline: Option<Duration>,
}

/// One photo of a run: the engine's outcome (with its no-fix reason and stage times) and the
/// truth to judge it by.
#[derive(Debug, Clone, PartialEq)]
pub struct Localized {
    /// The photo's file name, as listed in the metadata.
    pub filename: String,
    /// What localizing it ended in.
    pub outcome: Outcome,
    /// Its true position, when the metadata has one (never shown to the localizer).
    pub truth: Option<LatLon>,
}

impl Localized {
    /// The photo's row of the results CSV.
    pub fn to_row(&self) -> ResultRow {
        self.outcome.to_row(&self.filename, self.truth)
    }
}

/// Localizes every photo of `photos` (files under `images`), calling `progress` after each.
/// Truth is copied into the rows for evaluation and never shown to the localizer.
pub fn run(
    localizer: &Localizer,
    photos: &[PhotoMeta],
    images: &Path,
    options: BatchOptions,
    mut progress: impl FnMut(&Localized),
) -> Vec<Localized> {
    let mut tracker = Tracker::new(TrackerParams::default());
    let mut rows = Vec::with_capacity(photos.len());
    for (i, meta) in photos.iter().enumerate() {
        let bytes = listed_path(images, &meta.filename, options.paths)
            .map_err(|why| format!("refused: {why} (--allow-outside-paths reads it)"))
            .and_then(|path| std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display())));
        let outcome = match bytes {
            Err(why) => Outcome {
                result: Err(NoFixReason::UnreadableImage(why)),
                times: Default::default(),
                shortlist: Vec::new(),
            },
            Ok(bytes) => {
                let mut request = PhotoRequest::from_meta(meta, bytes);
                request.hfov_deg = options.hfov_deg.or(request.hfov_deg);
                request.prior = request.prior.or(options.prior);
                request.deadline = options.deadline.map(|d| Instant::now() + d);
                if options.track {
                    // Without capture times, assume the 1 Hz of a typical survey replay.
                    tracker.localize(localizer, &request, meta.timestamp_s.unwrap_or(i as f64))
                } else {
                    localizer.localize(&request)
                }
            }
        };
        let row = Localized {
            filename: meta.filename.clone(),
            outcome,
            truth: meta.truth,
        };
        progress(&row);
        rows.push(row);
    }
    rows
}
