//! A V4L2 camera (a USB/CSI camera on the companion computer) through the `v4l` crate,
//! memory-mapped buffers, MJPEG (preferred: the camera compresses) or YUYV (its luminance
//! bytes are taken as they are). A capture thread dequeues every buffer as the driver fills
//! it and keeps only the newest copy, so the driver's queue never holds stale frames; a grab
//! turns that one into a JPEG. Capture times are the driver's buffer timestamps
//! (`CLOCK_MONOTONIC`, when the first line was exposed or the frame was complete, depending
//! on the driver) mapped to the wall clock. A device that fails (unplugged) is reopened with
//! the same backoff as a stream.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

use parking_lot::Mutex;
use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::rtsp::MAX_BACKOFF;
use super::{luma_jpeg, Camera, CameraOptions, Grab, Shot};
use crate::AgentError;
use wildfix_geo::UnixMicros;

/// Buffers the driver fills in turn.
const BUFFERS: u32 = 4;

/// A raw frame: its bytes, its pixel layout and when it was taken.
struct Raw {
    bytes: Vec<u8>,
    mjpeg: bool,
    width: usize,
    height: usize,
    stride: usize,
    taken: UnixMicros,
}

/// A live V4L2 camera; its capture thread ends when it is dropped.
pub struct V4l2Camera {
    newest: Arc<Mutex<Option<Raw>>>,
    hfov_deg: Option<f64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl V4l2Camera {
    /// Opens `device` and starts capturing.
    ///
    /// # Errors
    /// [`AgentError::Camera`] when it cannot be opened or offers neither MJPEG nor YUYV.
    pub fn open(device: &Path, options: &CameraOptions) -> Result<Self, AgentError> {
        let newest = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (started, start) = mpsc::channel();
        let thread = {
            let (newest, stop, path) = (newest.clone(), stop.clone(), device.to_path_buf());
            std::thread::Builder::new()
                .name("v4l2".into())
                .spawn(move || capture(&path, &newest, &stop, started))
                .map_err(|e| AgentError::Camera(format!("{}: thread: {e}", device.display())))?
        };
        let camera = Self {
            newest,
            hfov_deg: options.hfov_deg,
            stop,
            thread: Some(thread),
        };
        match start.recv() {
            Ok(Ok(())) => Ok(camera),
            Ok(Err(why)) => Err(AgentError::Camera(format!("{}: {why}", device.display()))),
            Err(_) => Err(AgentError::Camera(format!(
                "{}: capture ended",
                device.display()
            ))),
        }
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Camera for V4l2Camera {
    fn grab(&mut self) -> Result<Grab, AgentError> {
        let Some(raw) = self.newest.lock().take() else {
            return Ok(Grab::default());
        };
        let jpeg = if raw.mjpeg {
            raw.bytes
        } else {
            // YUYV: Y0 U Y1 V, so every other byte is a luminance sample.
            let luma: Vec<u8> = raw.bytes.iter().step_by(2).copied().collect();
            luma_jpeg(&luma, raw.width, raw.height, raw.stride / 2)?
        };
        Ok(Grab {
            newest: Some(Shot::streamed(jpeg, raw.taken, self.hfov_deg)),
            passed: Vec::new(),
        })
    }
}

/// The capture loop: (re)opens the device and keeps its newest frame until `stop`. The first
/// opening's outcome goes to `started`; if it fails, the loop ends.
fn capture(
    device: &Path,
    newest: &Mutex<Option<Raw>>,
    stop: &AtomicBool,
    started: mpsc::Sender<Result<(), String>>,
) {
    let mut started = Some(started);
    let mut backoff = Duration::from_millis(500);
    while !stop.load(Ordering::Relaxed) {
        match stream(device, newest, stop, &mut started) {
            Ok(()) => return,
            Err(why) => match started.take() {
                Some(started) => {
                    let _ = started.send(Err(why));
                    return;
                }
                None => tracing::warn!("{}: {why}; reopening in {backoff:?}", device.display()),
            },
        }
        std::thread::sleep(backoff);
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// Captures from the device until `stop` (`Ok`) or it fails.
fn stream(
    device: &Path,
    newest: &Mutex<Option<Raw>>,
    stop: &AtomicBool,
    started: &mut Option<mpsc::Sender<Result<(), String>>>,
) -> Result<(), String> {
    let dev = Device::with_path(device).map_err(|e| format!("cannot open: {e}"))?;
    let mut format = dev.format().map_err(|e| format!("format: {e}"))?;
    let offered = format.fourcc;
    let mjpeg = FourCC::new(b"MJPG");
    let format = [mjpeg, FourCC::new(b"YUYV")]
        .into_iter()
        .find_map(|fourcc| {
            format.fourcc = fourcc;
            dev.set_format(&format).ok().filter(|f| f.fourcc == fourcc)
        })
        .ok_or_else(|| format!("neither MJPEG nor YUYV (it offers {offered})"))?;
    let mut frames = Stream::with_buffers(&dev, Type::VideoCapture, BUFFERS)
        .map_err(|e| format!("buffers: {e}"))?;
    if let Some(started) = started.take() {
        let _ = started.send(Ok(()));
    }
    tracing::info!("{}: capturing {format}", device.display());
    while !stop.load(Ordering::Relaxed) {
        let (bytes, meta) = frames.next().map_err(|e| format!("capture: {e}"))?;
        let used = bytes.len().min(meta.bytesused as usize);
        let stamp = meta.timestamp;
        let monotonic = meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
        let taken = if monotonic {
            wall_time_of_monotonic(micros(stamp.sec, stamp.usec))
        } else {
            UnixMicros::now()
        };
        *newest.lock() = Some(Raw {
            bytes: bytes[..used].to_vec(),
            mjpeg: format.fourcc == mjpeg,
            width: format.width as usize,
            height: format.height as usize,
            stride: format.stride as usize,
            taken,
        });
    }
    Ok(())
}

/// The wall time of a `CLOCK_MONOTONIC` time in µs: now, less how long ago that was.
fn wall_time_of_monotonic(monotonic_us: i64) -> UnixMicros {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    let now_us = micros(now.tv_sec, now.tv_nsec / 1000);
    let ago = u64::try_from(now_us - monotonic_us).unwrap_or(0);
    UnixMicros(UnixMicros::now().0.saturating_sub(ago))
}

/// Seconds and µs as C integers in µs (`time_t` and `c_long` are 32 bits on 32-bit ARM
/// companion computers, 64 here).
fn micros(sec: impl Into<i64>, usec: impl Into<i64>) -> i64 {
    sec.into() * 1_000_000 + usec.into()
}
