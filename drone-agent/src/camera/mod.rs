//! Live cameras behind one trait: an RTSP stream ([`rtsp`], H.264), a V4L2 device ([`v4l2`],
//! MJPEG or YUYV; cargo feature `v4l2`) and a folder the camera writes its photos into
//! ([`folder`]). Each keeps only its newest frame: [`Camera::grab`] hands it over (decoded
//! and encoded as the JPEG the wire carries only then) with its capture time on this
//! computer's clock, and the frames a stream passed over in between are gone, never queued.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use wildfix_dataset::PhotoMeta;
use wildfix_geo::{LatLon, UnixMicros};

use crate::source::Capture;
use crate::AgentError;

pub mod folder;
pub mod rtsp;
#[cfg(feature = "v4l2")]
pub mod v4l2;

/// A frame a camera took, ready to be prepared for the edge.
#[derive(Debug, Clone)]
pub struct Shot {
    /// The photo and what it says of itself (a stream frame: only its name and lens).
    pub capture: Capture,
    /// When it was taken, on this computer's clock.
    pub taken: UnixMicros,
}

impl Shot {
    /// A stream's frame taken at `taken`: named by that time, with the lens's field of view
    /// when known; its altitude and attitude are the autopilot's at that time.
    pub fn streamed(jpeg: Vec<u8>, taken: UnixMicros, hfov_deg: Option<f64>) -> Self {
        let meta = PhotoMeta {
            filename: frame_name(taken),
            hfov_deg,
            ..PhotoMeta::default()
        };
        Self {
            capture: Capture::new(meta, jpeg),
            taken,
        }
    }
}

/// A photo the camera passed over, with the reason (its row).
#[derive(Debug, Clone, PartialEq)]
pub struct Passed {
    /// The photo's name.
    pub filename: String,
    /// Its truth, when it said.
    pub truth: Option<LatLon>,
    /// Why it is not sent.
    pub why: String,
}

/// What a camera has at a capture slot.
#[derive(Debug, Default)]
pub struct Grab {
    /// Its newest frame not handed over before, if any.
    pub newest: Option<Shot>,
    /// The photos it passed over since the previous grab that are frames of the flight of
    /// their own (a folder's files); a stream's frames in between are not.
    pub passed: Vec<Passed>,
}

/// A live camera.
pub trait Camera: Send {
    /// The newest frame since the previous call.
    ///
    /// # Errors
    /// When the camera cannot be read any more (a stream reconnects by itself instead: it
    /// has no new frame meanwhile).
    fn grab(&mut self) -> Result<Grab, AgentError>;
}

/// Which camera: `rtsp://HOST[:PORT]/PATH`, `v4l2:/dev/videoN`, or a folder (`folder:DIR`,
/// or a bare path).
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSpec {
    /// An RTSP stream carrying H.264.
    Rtsp(url::Url),
    /// A V4L2 device.
    V4l2(PathBuf),
    /// A folder the camera writes JPEGs into, with their EXIF capture times.
    Folder(PathBuf),
}

impl FromStr for CameraSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.starts_with("rtsp://") || s.starts_with("rtsps://") {
            let url = url::Url::parse(s).map_err(|e| format!("{s}: {e}"))?;
            if url.host_str().is_none_or(str::is_empty) {
                return Err(format!("{s}: no host"));
            }
            Ok(Self::Rtsp(url))
        } else if let Some(device) = s.strip_prefix("v4l2:") {
            Ok(Self::V4l2(device.into()))
        } else if s.contains("://") {
            Err(format!(
                "{s}: not a camera (rtsp://HOST/PATH, v4l2:/dev/videoN or a folder)"
            ))
        } else {
            Ok(Self::Folder(s.strip_prefix("folder:").unwrap_or(s).into()))
        }
    }
}

impl fmt::Display for CameraSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Rtsp(url) => {
                // Never a password in a log line.
                let mut shown = url.clone();
                if shown.password().is_some() {
                    let _ = shown.set_password(Some("***"));
                }
                write!(f, "{shown}")
            }
            Self::V4l2(device) => write!(f, "v4l2:{}", device.display()),
            Self::Folder(dir) => write!(f, "folder {}", dir.display()),
        }
    }
}

/// What a camera needs besides where it is.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraOptions {
    /// The lens's horizontal field of view, degrees (streams carry none; a folder's photos
    /// have their own in EXIF). Unknown: the engine measures it from the match.
    pub hfov_deg: Option<f64>,
}

/// Opens the camera: for a stream, connects and checks it carries video the agent decodes.
///
/// # Errors
/// [`AgentError::Camera`] when it cannot be reached or its video is not one the agent reads,
/// within [`rtsp::CONNECT_TIMEOUT`] for a stream; [`AgentError::Invalid`] for a V4L2 device
/// in a build without the `v4l2` feature.
pub fn open(spec: &CameraSpec, options: &CameraOptions) -> Result<Box<dyn Camera>, AgentError> {
    Ok(match spec {
        CameraSpec::Rtsp(url) => Box::new(rtsp::RtspCamera::open(url.clone(), options)?),
        CameraSpec::Folder(dir) => Box::new(folder::FolderCamera::new(dir)),
        #[cfg(feature = "v4l2")]
        CameraSpec::V4l2(device) => Box::new(v4l2::V4l2Camera::open(device, options)?),
        #[cfg(not(feature = "v4l2"))]
        CameraSpec::V4l2(_) => {
            return Err(AgentError::Invalid(
                "this drone-agent was built without V4L2 cameras (cargo feature `v4l2`)".into(),
            ))
        }
    })
}

/// A stream frame's name: its capture time, UTC to the microsecond.
fn frame_name(taken: UnixMicros) -> String {
    i64::try_from(taken.0)
        .ok()
        .and_then(chrono::DateTime::from_timestamp_micros)
        .map_or_else(
            || format!("{}.jpg", taken.0),
            |t| format!("{}.jpg", t.format("%Y-%m-%dT%H-%M-%S%.6fZ")),
        )
}

/// `pixels` (8-bit luminance, `stride` bytes a row) as the JPEG a frame starts from: the
/// engine matches luminance only, and [`crate::prepare::fit_jpeg`] passes it on unchanged
/// when it fits the uplink's budget.
pub(crate) fn luma_jpeg(
    pixels: &[u8],
    width: usize,
    height: usize,
    stride: usize,
) -> Result<Vec<u8>, AgentError> {
    // A device may report any stride (V4L2 drivers set it themselves): rows shorter than the
    // image are a bad frame, not a panic.
    if stride < width || width == 0 {
        return Err(AgentError::Camera(format!(
            "bad frame layout: {width} px wide, rows of {stride} bytes"
        )));
    }
    let rows = pixels
        .chunks(stride)
        .take(height)
        .flat_map(|row| row.get(..width).unwrap_or(row).iter().copied());
    let gray = image::GrayImage::from_vec(
        u32::try_from(width).unwrap_or(u32::MAX),
        u32::try_from(height).unwrap_or(u32::MAX),
        rows.collect(),
    )
    .ok_or_else(|| AgentError::Camera(format!("short frame: {width}x{height} px")))?;
    crate::prepare::encode_jpeg(&gray, crate::prepare::FIRST_QUALITY).map_err(AgentError::Camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_specs() {
        assert!(matches!(
            "rtsp://10.0.0.5:8554/cam".parse(),
            Ok(CameraSpec::Rtsp(u)) if u.port() == Some(8554)
        ));
        assert_eq!(
            "v4l2:/dev/video2".parse(),
            Ok(CameraSpec::V4l2("/dev/video2".into()))
        );
        assert_eq!(
            "folder:/mnt/dcim".parse(),
            Ok(CameraSpec::Folder("/mnt/dcim".into()))
        );
        assert_eq!("dcim".parse(), Ok(CameraSpec::Folder("dcim".into())));
        assert!("http://cam/x".parse::<CameraSpec>().is_err());
        let secret: CameraSpec = "rtsp://u:p4ss@cam/x".parse().expect("spec");
        assert_eq!(secret.to_string(), "rtsp://u:***@cam/x");
        assert!("rtsp:///x".parse::<CameraSpec>().is_err());
        assert_eq!(
            frame_name(UnixMicros(1_765_906_201_123_456)),
            "2025-12-16T17-30-01.123456Z.jpg"
        );
    }
}
