//! Running a dataset (WildNav's `photo_metadata.csv` + images) through the localizer, photo by
//! photo, optionally tracking along the sequence.

use std::path::Path;

use crate::localizer::{Localizer, PhotoRequest};
use crate::outcome::{NoFixReason, Outcome};
use crate::photo::{listed_path, read_bytes, PathPolicy, PhotoMeta};
use crate::report::ResultRow;
use crate::tracking::{Tracker, TrackerParams};
use wildfix_geo::Prior;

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
}

/// Localizes every photo of `photos` (files under `images`), calling `progress` after each.
/// Truth is copied into the rows for evaluation and never shown to the localizer.
pub fn run(
    localizer: &Localizer,
    photos: &[PhotoMeta],
    images: &Path,
    options: BatchOptions,
    mut progress: impl FnMut(&ResultRow),
) -> Vec<ResultRow> {
    let mut tracker = Tracker::new(TrackerParams::default());
    let mut rows = Vec::with_capacity(photos.len());
    for (i, meta) in photos.iter().enumerate() {
        let bytes = listed_path(images, &meta.filename, options.paths)
            .map_err(|why| format!("refused: {why} (--allow-outside-paths reads it)"))
            .and_then(|path| read_bytes(&path).map_err(|e| e.to_string()));
        let outcome = match bytes {
            Err(why) => Outcome {
                result: Err(NoFixReason::UnreadableImage(why)),
                times: Default::default(),
            },
            Ok(bytes) => {
                let mut request = PhotoRequest::from_meta(meta, bytes);
                request.hfov_deg = options.hfov_deg.or(request.hfov_deg);
                request.prior = request.prior.or(options.prior);
                if options.track {
                    // Without capture times, assume the 1 Hz of a typical survey replay.
                    tracker.localize(localizer, &request, meta.timestamp_s.unwrap_or(i as f64))
                } else {
                    localizer.localize(&request)
                }
            }
        };
        let row = ResultRow {
            filename: meta.filename.clone(),
            outcome,
            truth: meta.truth,
        };
        progress(&row);
        rows.push(row);
    }
    rows
}
