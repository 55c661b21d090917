//! # wildfix datasets and results
//!
//! What the project reads and writes as files, with no engine and no network, so the drone
//! agent, the edge and the evaluation tools share one reader and one writer:
//! - [`metadata`]: WildNav's `photo_metadata.csv`, read and written ([`PhotoMeta`], one row
//!   per photo);
//! - [`exif`]: what a camera writes into a JPEG (field of view, capture time, DJI's XMP
//!   attitude and altitude, the EXIF GPS truth);
//! - [`paths`]: file names read from a CSV, kept inside its folder;
//! - [`results`]: the results CSV, one [`ResultRow`] per photo whoever produced it;
//! - [`summary`]: the thesis' results table of a run and the one [`summary::percentile`];
//! - [`track`]: the fixes as GeoJSON, KML or GPX tracks.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

mod error;
pub mod exif;
pub mod metadata;
pub mod paths;
pub mod results;
pub mod summary;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
pub mod track;

pub use error::DatasetError;
pub use metadata::{
    read_photo_metadata, MetadataWriter, PhotoMeta, METADATA_COLUMNS, METADATA_FILE,
};
pub use paths::{listed_path, PathPolicy};
pub use results::{write_results_csv, ResultRow, ResultsWriter, Side, HEADER};
pub use summary::{Summary, LOCALIZED_THRESHOLD_M};
pub use track::{write_track, write_track_file, TrackFormat};
