//! Where the agent's camera frames come from when replaying a flight: a WildNav dataset
//! (`photo_metadata.csv` + images) or a folder of DJI JPEGs with their EXIF and XMP.

use std::path::{Path, PathBuf};

use wildfix_engine::geo::LatLon;
use wildfix_engine::localizer::PhotoRequest;
use wildfix_engine::photo::{self, PhotoMeta};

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
/// the metadata's folder).
///
/// # Errors
/// [`AgentError::Engine`] when the metadata or an image cannot be read.
pub fn load_wildnav(metadata: &Path, images: Option<&Path>) -> Result<Vec<Capture>, AgentError> {
    let dir = images
        .map(Path::to_path_buf)
        .unwrap_or_else(|| metadata.parent().map(Path::to_path_buf).unwrap_or_default());
    photo::read_photo_metadata(metadata)?
        .iter()
        .map(|meta| {
            Ok(Capture::from_meta(
                meta,
                photo::read_bytes(&dir.join(&meta.filename))?,
            ))
        })
        .collect()
}

/// Reads every `*.jpg`/`*.jpeg` of `dir`, in file name order, with attitude and altitude from
/// DJI's XMP (`drone-dji:` attributes) and truth from the EXIF GPS position.
///
/// # Errors
/// [`AgentError::Io`] when the folder or a file cannot be read.
pub fn load_dji_folder(dir: &Path) -> Result<Vec<Capture>, AgentError> {
    let io = |path: &Path, source| AgentError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
        })
        .collect();
    files.sort();
    files
        .iter()
        .map(|path| {
            let bytes = std::fs::read(path).map_err(|e| io(path, e))?;
            Ok(dji_capture(
                path.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                bytes,
            ))
        })
        .collect()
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
}
