//! Where the agent's camera frames come from when replaying a flight: a WildNav dataset
//! (`photo_metadata.csv` + images) or a folder of DJI JPEGs with their EXIF and XMP.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use wildfix_engine::localizer::PhotoRequest;
use wildfix_engine::photo::{self, PathPolicy, PhotoMeta};
use wildfix_engine::EngineError;
use wildfix_geo::LatLon;

use crate::AgentError;

/// One captured photo with what the drone knew when it took it, plus the truth for evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    /// File name, used as the row name in the results.
    pub filename: String,
    /// True position (evaluation only; never sent).
    pub truth: Option<LatLon>,
    /// The image as it came off the camera and the drone's own estimates, in the engine's terms.
    pub request: PhotoRequest,
}

impl Capture {
    /// A capture from a WildNav metadata row and its image bytes.
    pub fn from_meta(meta: &PhotoMeta, bytes: Vec<u8>) -> Self {
        let mut request = PhotoRequest::from_meta(meta, bytes);
        // Re-encoding on the drone drops EXIF, so read the field of view now.
        request.hfov_deg = request
            .hfov_deg
            .or_else(|| photo::exif_hfov_deg(&request.bytes));
        Self {
            filename: meta.filename.clone(),
            truth: meta.truth,
            request,
        }
    }
}

/// Reads a WildNav dataset: the rows of `metadata` with their images from `images` (default:
/// the metadata's folder), which their file names must not leave unless `paths` allows it.
///
/// # Errors
/// [`AgentError::Engine`] when the metadata or an image cannot be read, or a row names a
/// file outside the images folder.
pub fn load_wildnav(
    metadata: &Path,
    images: Option<&Path>,
    paths: PathPolicy,
) -> Result<Vec<Capture>, AgentError> {
    let dir = images
        .map(Path::to_path_buf)
        .unwrap_or_else(|| metadata.parent().map(Path::to_path_buf).unwrap_or_default());
    (1..)
        .zip(photo::read_photo_metadata(metadata)?)
        .map(|(row, meta)| {
            let path = photo::listed_path(&dir, &meta.filename, paths).map_err(|why| {
                EngineError::Invalid(format!(
                    "{} row {row}: refused: {why} (--allow-outside-paths reads it)",
                    metadata.display()
                ))
            })?;
            Ok(Capture::from_meta(&meta, photo::read_bytes(&path)?))
        })
        .collect()
}

/// Reads every `*.jpg`/`*.jpeg` of `dir`, in file name order, with attitude and altitude from
/// DJI's XMP (`drone-dji:` attributes) and truth from the EXIF GPS position.
///
/// # Errors
/// [`AgentError::Io`] when the folder or a file cannot be read.
pub fn load_dji_folder(dir: &Path) -> Result<Vec<Capture>, AgentError> {
    jpegs(dir)?
        .iter()
        .map(|path| {
            let bytes = std::fs::read(path).map_err(|e| io_error(path, e))?;
            Ok(dji_capture(file_name(path), bytes))
        })
        .collect()
}

fn io_error(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The `*.jpg`/`*.jpeg` files of `dir`, in file name order.
fn jpegs(dir: &Path) -> Result<Vec<PathBuf>, AgentError> {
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

/// A camera folder watched for new photos: [`FolderWatch::changed`] lists the JPEGs that
/// appeared, or changed, since they were last read with [`FolderWatch::read`]. Photos are
/// read one at a time, so a card full of old photos never sits in memory at once.
#[derive(Debug)]
pub struct FolderWatch {
    dir: PathBuf,
    /// Size and modification time of every file already read: a file still being written
    /// comes back once complete.
    seen: HashMap<PathBuf, (u64, Option<SystemTime>)>,
}

impl FolderWatch {
    /// Watches `dir`; the photos already in it count as new at first.
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            seen: HashMap::new(),
        }
    }

    /// The new or changed photos, in file name order.
    ///
    /// # Errors
    /// [`AgentError::Io`] when the folder cannot be listed.
    pub fn changed(&self) -> Result<Vec<PathBuf>, AgentError> {
        Ok(jpegs(&self.dir)?
            .into_iter()
            .filter(|path| stamp(path).is_some_and(|stamp| self.seen.get(path) != Some(&stamp)))
            .collect())
    }

    /// A photo's file name and bytes, marking it read; `None` (and retried next time) when
    /// it cannot be read now.
    pub fn read(&mut self, path: &Path) -> Option<(String, Vec<u8>)> {
        let stamp = stamp(path)?;
        match std::fs::read(path) {
            Ok(bytes) => {
                self.seen.insert(path.to_path_buf(), stamp);
                Some((file_name(path), bytes))
            }
            Err(e) => {
                tracing::warn!("{}: {e}", path.display());
                None
            }
        }
    }
}

/// A file's size and modification time.
fn stamp(path: &Path) -> Option<(u64, Option<SystemTime>)> {
    let meta = std::fs::metadata(path).ok()?;
    Some((meta.len(), meta.modified().ok()))
}

/// When a JPEG was taken, microseconds since the Unix epoch: its EXIF `DateTimeOriginal`
/// with `SubSecTimeOriginal` and `OffsetTimeOriginal` when present (without an offset the
/// camera clock is taken to be UTC). `None` without a readable capture time.
pub fn exif_capture_time_us(bytes: &[u8]) -> Option<u64> {
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let ascii = |tag| match exif.get_field(tag, exif::In::PRIMARY).map(|f| &f.value) {
        Some(exif::Value::Ascii(v)) => v.first().cloned(),
        _ => None,
    };
    let mut time = exif::DateTime::from_ascii(&ascii(exif::Tag::DateTimeOriginal)?).ok()?;
    // A malformed sub-second or offset leaves that part out, as if absent.
    if let Some(subsec) = ascii(exif::Tag::SubSecTimeOriginal) {
        let _ = time.parse_subsec(&subsec);
    }
    if let Some(offset) = ascii(exif::Tag::OffsetTimeOriginal) {
        let _ = time.parse_offset(&offset);
    }
    unix_us(&time)
}

/// An EXIF date and time as microseconds since the Unix epoch.
fn unix_us(t: &exif::DateTime) -> Option<u64> {
    let local = chrono::NaiveDate::from_ymd_opt(t.year.into(), t.month.into(), t.day.into())?
        .and_hms_nano_opt(
            t.hour.into(),
            t.minute.into(),
            t.second.into(),
            t.nanosecond.unwrap_or(0),
        )?;
    let utc = local - chrono::TimeDelta::minutes(t.offset.unwrap_or(0).into());
    u64::try_from(utc.and_utc().timestamp_micros()).ok()
}

/// A capture from a DJI JPEG. Missing tags stay `None`; the edge then answers with the reason.
pub fn dji_capture(filename: String, bytes: Vec<u8>) -> Capture {
    let xmp = |name: &str| {
        xmp_attribute(&bytes, name)
            .and_then(|v| v.trim_start_matches('+').parse::<f64>().ok())
            .filter(|v| v.is_finite())
    };
    Capture {
        filename,
        truth: exif_gps(&bytes),
        request: PhotoRequest {
            altitude: xmp("RelativeAltitude"),
            yaw_deg: xmp("GimbalYawDegree").or_else(|| xmp("FlightYawDegree")),
            pitch_deg: xmp("GimbalPitchDegree"),
            roll_deg: xmp("GimbalRollDegree"),
            hfov_deg: photo::exif_hfov_deg(&bytes),
            prior: None,
            bytes,
        },
    }
}

/// The value of the XMP attribute `drone-dji:<name>="..."` in a JPEG, found by scanning the
/// bytes: DJI writes its XMP packet as plain text in an APP1 segment, so no XML parser is needed.
pub fn xmp_attribute(bytes: &[u8], name: &str) -> Option<String> {
    let needle = format!("drone-dji:{name}=\"");
    let start = find(bytes, needle.as_bytes())? + needle.len();
    let len = bytes
        .get(start..)?
        .iter()
        .take(64)
        .position(|&b| b == b'"')?;
    std::str::from_utf8(&bytes[start..start + len])
        .ok()
        .map(str::to_owned)
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The EXIF GPS position of a JPEG, when it has one.
fn exif_gps(bytes: &[u8]) -> Option<LatLon> {
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let coordinate = |value: exif::Tag, reference: exif::Tag, negative: u8| -> Option<f64> {
        let field = exif.get_field(value, exif::In::PRIMARY)?;
        let exif::Value::Rational(parts) = &field.value else {
            return None;
        };
        let [d, m, s] = parts.as_slice() else {
            return None;
        };
        let deg = d.to_f64() + m.to_f64() / 60.0 + s.to_f64() / 3600.0;
        let sign = match exif
            .get_field(reference, exif::In::PRIMARY)
            .map(|f| &f.value)
        {
            Some(exif::Value::Ascii(v)) if v.first().and_then(|s| s.first()) == Some(&negative) => {
                -1.0
            }
            _ => 1.0,
        };
        Some(sign * deg)
    };
    let lat = coordinate(exif::Tag::GPSLatitude, exif::Tag::GPSLatitudeRef, b'S')?;
    let lon = coordinate(exif::Tag::GPSLongitude, exif::Tag::GPSLongitudeRef, b'W')?;
    LatLon::new(lat, lon).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_dji_xmp_attributes() {
        let mut bytes = vec![0xFF, 0xD8];
        bytes.extend_from_slice(
            br#"<rdf:Description drone-dji:RelativeAltitude="+119.98" drone-dji:GimbalYawDegree="-4.70" drone-dji:GimbalPitchDegree="-90.30" drone-dji:GimbalRollDegree="+0.00" drone-dji:FlightYawDegree="+1.60"/>"#,
        );
        let c = dji_capture("a.jpg".into(), bytes);
        assert_eq!(c.request.altitude, Some(119.98));
        assert_eq!(c.request.yaw_deg, Some(-4.7));
        assert_eq!(c.request.pitch_deg, Some(-90.3));
        assert_eq!(c.request.roll_deg, Some(0.0));
        assert_eq!(c.truth, None);
        assert_eq!(xmp_attribute(b"drone-dji:X=\"unterminated", "X"), None);
    }

    #[test]
    fn exif_times_become_unix_time() {
        let mut t = exif::DateTime::from_ascii(b"2026:12:16 07:30:05").unwrap();
        assert_eq!(unix_us(&t), Some(1_797_406_205_000_000));
        t.parse_subsec(b"25").unwrap();
        t.parse_offset(b"+02:00").unwrap();
        assert_eq!(unix_us(&t), Some(1_797_406_205_250_000 - 7_200_000_000));
        t.month = 13;
        assert_eq!(unix_us(&t), None);
        assert_eq!(exif_capture_time_us(b"not a jpeg"), None);
    }
}
