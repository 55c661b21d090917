//! Where the agent's camera frames come from: when replaying a flight, a WildNav dataset
//! (`photo_metadata.csv` + images) or a folder of DJI JPEGs with their EXIF and XMP, as
//! [`Photos`] read one at a time. Live cameras are [`crate::camera`]s.

use std::path::{Path, PathBuf};

use wildfix_dataset::exif::{dji_metadata, exif_hfov_deg};
use wildfix_dataset::{listed_path, read_photo_metadata, DatasetError, PathPolicy, PhotoMeta};

use wildfix_geo::LatLon;

use crate::AgentError;

/// One captured photo with what the drone knew when it took it, plus the truth for evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    /// The photo's metadata: file name (the row name in the results), altitude, attitude,
    /// field of view, prior, and the truth (evaluation only; never sent).
    pub meta: PhotoMeta,
    /// The image as it came off the camera.
    pub jpeg: Vec<u8>,
}

impl Capture {
    /// A capture from a metadata row and its image bytes. Re-encoding on the drone drops
    /// EXIF, so the field of view is read from it now when the row has none.
    pub fn new(mut meta: PhotoMeta, jpeg: Vec<u8>) -> Self {
        meta.hfov_deg = meta.hfov_deg.or_else(|| exif_hfov_deg(&jpeg));
        Self { meta, jpeg }
    }

    /// A capture from a DJI JPEG: metadata from its XMP and EXIF.
    pub fn dji(filename: String, jpeg: Vec<u8>) -> Self {
        Self::new(dji_metadata(filename, &jpeg), jpeg)
    }
}

/// A photo the source names but could not read: it becomes that frame's not-sent row.
#[derive(Debug, thiserror::Error)]
#[error("{filename}: {error}")]
pub struct Unread {
    /// The photo's file name (the row name).
    pub filename: String,
    /// Its truth when the metadata gave one.
    pub truth: Option<LatLon>,
    /// Why it could not be read.
    pub error: AgentError,
}

/// A photo a flight can replay: a capture already in memory, or one of [`Photos`].
pub trait IntoCapture {
    /// The capture, or why its photo could not be read.
    ///
    /// # Errors
    /// [`Unread`] when the photo could not be read.
    fn into_capture(self) -> Result<Capture, Unread>;
}

impl IntoCapture for Capture {
    fn into_capture(self) -> Result<Capture, Unread> {
        Ok(self)
    }
}

impl IntoCapture for &Capture {
    fn into_capture(self) -> Result<Capture, Unread> {
        Ok(self.clone())
    }
}

impl IntoCapture for Result<Capture, Unread> {
    fn into_capture(self) -> Result<Capture, Unread> {
        self
    }
}

/// A recorded flight's photos in order, each read from disk only when the iterator reaches
/// it, so a long flight never sits in memory at once. Its length is known from the start.
#[derive(Debug)]
pub struct Photos(std::vec::IntoIter<Listed>);

/// A photo listed when its source was opened, not yet read.
#[derive(Debug)]
enum Listed {
    /// A WildNav metadata row and its image.
    Wildnav(PhotoMeta, PathBuf),
    /// A DJI JPEG, whose metadata is inside it.
    Dji(PathBuf),
}

impl Iterator for Photos {
    type Item = Result<Capture, Unread>;

    fn next(&mut self) -> Option<Self::Item> {
        let (path, meta) = match self.0.next()? {
            Listed::Wildnav(meta, path) => (path, Some(meta)),
            Listed::Dji(path) => (path, None),
        };
        Some(match std::fs::read(&path) {
            Ok(jpeg) => Ok(match meta {
                Some(meta) => Capture::new(meta, jpeg),
                None => Capture::dji(file_name(&path), jpeg),
            }),
            Err(e) => Err(Unread {
                filename: meta
                    .as_ref()
                    .map_or_else(|| file_name(&path), |m| m.filename.clone()),
                truth: meta.and_then(|m| m.truth),
                error: io_error(&path, e),
            }),
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.0.size_hint()
    }
}

impl ExactSizeIterator for Photos {}

/// Opens a WildNav dataset: the rows of `metadata` with their images from `images` (default:
/// the metadata's folder), which their file names must not leave unless `paths` allows it.
/// The metadata is read and every path checked now; the images as they are replayed.
///
/// # Errors
/// [`AgentError::Dataset`] when the metadata cannot be read, or a row names a file outside
/// the images folder.
pub fn open_wildnav(
    metadata: &Path,
    images: Option<&Path>,
    paths: PathPolicy,
) -> Result<Photos, AgentError> {
    let dir = images
        .map(Path::to_path_buf)
        .unwrap_or_else(|| metadata.parent().map(Path::to_path_buf).unwrap_or_default());
    let listed = (1..)
        .zip(read_photo_metadata(metadata)?)
        .map(|(row, meta)| {
            let path = listed_path(&dir, &meta.filename, paths).map_err(|why| {
                DatasetError::invalid(
                    metadata,
                    format!("row {row}: refused: {why} (--allow-outside-paths reads it)"),
                )
            })?;
            Ok(Listed::Wildnav(meta, path))
        })
        .collect::<Result<Vec<_>, AgentError>>()?;
    Ok(Photos(listed.into_iter()))
}

/// Opens a folder of DJI photos: every `*.jpg`/`*.jpeg` of `dir`, in file name order, with
/// attitude and altitude from DJI's XMP (`drone-dji:` attributes) and truth from the EXIF GPS
/// position, read as they are replayed.
///
/// # Errors
/// [`AgentError::Io`] when the folder cannot be listed.
pub fn open_dji_folder(dir: &Path) -> Result<Photos, AgentError> {
    let listed: Vec<Listed> = jpegs(dir)?.into_iter().map(Listed::Dji).collect();
    Ok(Photos(listed.into_iter()))
}

pub(crate) fn io_error(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The `*.jpg`/`*.jpeg` files of `dir`, in file name order.
pub(crate) fn jpegs(dir: &Path) -> Result<Vec<PathBuf>, AgentError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io_error(dir, e))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
        })
        .collect();
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn photos_are_read_when_reached() {
        let dir = tempfile::tempdir().expect("dir");
        for name in ["a.jpg", "b.jpg", "notes.txt"] {
            std::fs::write(dir.path().join(name), b"not a real jpeg").expect("write");
        }
        let mut photos = open_dji_folder(dir.path()).expect("open");
        assert_eq!(photos.len(), 2, "JPEGs only");
        // Gone after opening: its frame's row, not the end of the flight.
        std::fs::remove_file(dir.path().join("a.jpg")).expect("remove");
        let gone = photos.next().expect("a").expect_err("a is gone");
        assert_eq!(gone.filename, "a.jpg");
        let b = photos.next().expect("b").expect("b is read");
        assert_eq!(b.meta.filename, "b.jpg");
        assert!(photos.next().is_none());
    }
}
