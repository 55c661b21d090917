//! An RTSP camera: H.264 video received with `retina` (RTP interleaved on the RTSP TCP
//! connection: it crosses NATs and firewalls, and retina's UDP transport has no reorder
//! buffer) and decoded with Cisco's openh264 (built from its bundled source), luminance only.
//!
//! Decoding only what is sent: a P-frame is decoded from the frames before it, back to the
//! last key frame, so the decoder cannot skip frames. A receive thread keeps the access units
//! since the last one decoded, from the newest key frame on (a key frame makes the ones before
//! it useless); a grab decodes them in a burst and converts and encodes only the newest. Frames
//! of a GOP the agent never grabs from are never decoded, and colour conversion and JPEG
//! encoding, the costly part, happen once per frame sent. The price is a burst of decoding at
//! each grab (up to a GOP, e.g. 30 units for a 1 s GOP at 30 fps); the units kept are bounded
//! ([`MAX_PENDING`]), beyond which the oldest are decoded as they come. Streams with B-frames
//! are not reordered: openh264 decodes without delay, so cameras should send the baseline or
//! constrained-baseline profile, which drone cameras and encoders for live video do.
//!
//! Capture times: RTP timestamps mapped to this computer's clock by the stream's RTCP sender
//! reports when the camera's clock agrees with ours, else by the least delay seen (each
//! frame's arrival less its RTP time, at its minimum over the stream): that places a frame at
//! the time it would have arrived over the fastest path, which errs late by the camera's own
//! latency only.
//!
//! A stream that breaks or stalls ([`STALL`]) is reconnected with a backoff (0.5 s, doubling,
//! at most [`MAX_BACKOFF`]); meanwhile the camera has no new frame. The first connection must
//! succeed within [`CONNECT_TIMEOUT`], with an H.264 video stream: an unreachable camera or one
//! that sends something else is an error at once.

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use futures::StreamExt;
use openh264::decoder::Decoder;
use openh264::formats::YUVSource;
use parking_lot::Mutex;
use retina::client::{Credentials, PlayOptions, Session, SessionOptions, SetupOptions, Transport};
use retina::codec::{CodecItem, FrameFormat};
use tokio::sync::{oneshot, watch};
use url::Url;

use super::{luma_jpeg, Camera, CameraOptions, Grab, Shot};
use crate::AgentError;
use wildfix_geo::UnixMicros;

/// Longest wait for a stream to start playing (connect, DESCRIBE, SETUP, PLAY).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// A playing stream without a frame for this long is lost, and reconnected.
pub const STALL: Duration = Duration::from_secs(5);
/// Longest wait between two reconnection attempts.
pub const MAX_BACKOFF: Duration = Duration::from_secs(8);
/// Access units kept undecoded at most: 10 s at 30 fps, about 10 MB at 8 Mbit/s.
const MAX_PENDING: usize = 300;
/// An RTCP sender report maps a frame to at most this long before it arrived (a camera's
/// latency), and not after: outside it the camera's clock is not ours.
const MAX_LATENCY_US: i64 = 2_000_000;

/// A live RTSP camera; its receive thread ends when it is dropped.
pub struct RtspCamera {
    gop: Arc<Mutex<Gop>>,
    hfov_deg: Option<f64>,
    /// Dropped to stop the receive thread.
    stop: Option<watch::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl RtspCamera {
    /// Connects to `url` and starts receiving.
    ///
    /// # Errors
    /// [`AgentError::Camera`] when the stream does not play within [`CONNECT_TIMEOUT`] or has
    /// no H.264 video.
    pub fn open(mut url: Url, options: &CameraOptions) -> Result<Self, AgentError> {
        let creds = take_credentials(&mut url);
        let decoder = new_decoder()?;
        let gop = Arc::new(Mutex::new(Gop::new(decoder)));
        let (stop, stopped) = watch::channel(());
        let (started, start) = oneshot::channel();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| AgentError::Camera(format!("{url}: runtime: {e}")))?;
        let receiving = receive(url.clone(), creds, gop.clone(), stopped, started);
        let thread = std::thread::Builder::new()
            .name("rtsp".into())
            .spawn(move || runtime.block_on(receiving))
            .map_err(|e| AgentError::Camera(format!("{url}: thread: {e}")))?;
        let camera = Self {
            gop,
            hfov_deg: options.hfov_deg,
            stop: Some(stop),
            thread: Some(thread),
        };
        // The receive thread bounds the wait by CONNECT_TIMEOUT.
        match start.blocking_recv() {
            Ok(Ok(())) => Ok(camera),
            Ok(Err(why)) => Err(AgentError::Camera(format!("{url}: {why}"))),
            Err(_) => Err(AgentError::Camera(format!("{url}: receiver ended"))),
        }
    }
}

impl Drop for RtspCamera {
    fn drop(&mut self) {
        self.stop.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Camera for RtspCamera {
    fn grab(&mut self) -> Result<Grab, AgentError> {
        let newest = self.gop.lock().decode_newest()?;
        Ok(Grab {
            newest: newest.map(|(jpeg, taken)| Shot::streamed(jpeg, taken, self.hfov_deg)),
            passed: Vec::new(),
        })
    }
}

fn new_decoder() -> Result<Decoder, AgentError> {
    Decoder::new().map_err(|e| AgentError::Camera(format!("H.264 decoder: {e}")))
}

/// The decoder and the access units it has not seen yet.
struct Gop {
    decoder: Decoder,
    /// Annex B access units (parameter sets before key frames) with their capture times.
    pending: Vec<(Vec<u8>, UnixMicros)>,
    /// Whether the decoder has had the key frame the pending units follow.
    keyed: bool,
}

impl Gop {
    fn new(decoder: Decoder) -> Self {
        Self {
            decoder,
            pending: Vec::new(),
            keyed: false,
        }
    }

    /// Keeps an access unit for the decoder; units before the first key frame are useless.
    fn push(&mut self, unit: Vec<u8>, taken: UnixMicros, key: bool) {
        if key {
            self.pending.clear();
            self.keyed = true;
        } else if !self.keyed {
            return;
        }
        self.pending.push((unit, taken));
        if self.pending.len() > MAX_PENDING {
            let older: Vec<_> = self.pending.drain(..MAX_PENDING / 2).collect();
            for (unit, _) in older {
                if let Err(e) = self.decoder.decode(&unit) {
                    self.broken(&e);
                    return;
                }
            }
        }
    }

    /// A new stream: the decoder starts again at its first key frame.
    fn restart(&mut self, decoder: Decoder) {
        *self = Self::new(decoder);
    }

    /// A corrupt unit: wait for the next key frame.
    fn broken(&mut self, e: &openh264::Error) {
        tracing::warn!("H.264: {e}; waiting for the next key frame");
        self.pending.clear();
        self.keyed = false;
    }

    /// Decodes the pending units; the newest as a JPEG, with its capture time. `None` when
    /// no unit came since the previous call (or the stream broke).
    fn decode_newest(&mut self) -> Result<Option<(Vec<u8>, UnixMicros)>, AgentError> {
        let Some(&(_, taken)) = self.pending.last() else {
            return Ok(None);
        };
        let units = std::mem::take(&mut self.pending);
        let last = units.len() - 1;
        for (i, (unit, _)) in units.iter().enumerate() {
            match self.decoder.decode(unit) {
                Err(e) => {
                    self.broken(&e);
                    return Ok(None);
                }
                Ok(Some(picture)) if i == last => {
                    let (width, height) = picture.dimensions();
                    let stride = picture.strides().0;
                    return luma_jpeg(picture.y(), width, height, stride)
                        .map(|jpeg| Some((jpeg, taken)));
                }
                Ok(_) => {}
            }
        }
        Ok(None)
    }
}

/// Maps RTP times (µs of the stream's clock) to this computer's clock.
#[derive(Debug, Default)]
struct Clock {
    /// From the last usable RTCP sender report: Unix µs - RTP µs.
    reported: Option<i64>,
    /// The least arrival - RTP µs seen.
    least_delay: Option<i64>,
}

impl Clock {
    /// An RTCP sender report: the RTP time `rtp_us` was `unix_us` on the camera's clock.
    fn report(&mut self, rtp_us: i64, unix_us: i64) {
        // Saturating: a camera's clock may be anything.
        self.reported = Some(unix_us.saturating_sub(rtp_us));
    }

    /// The capture time of a frame of RTP time `rtp_us` that arrived at `arrived_us`.
    fn capture_time(&mut self, rtp_us: i64, arrived_us: i64) -> UnixMicros {
        let delay = arrived_us.saturating_sub(rtp_us);
        let least = self.least_delay.map_or(delay, |l| l.min(delay));
        self.least_delay = Some(least);
        let reported = self
            .reported
            .map(|offset| rtp_us.saturating_add(offset))
            .filter(|&t| t <= arrived_us && arrived_us.saturating_sub(t) <= MAX_LATENCY_US);
        let taken = reported.unwrap_or(rtp_us.saturating_add(least));
        UnixMicros(u64::try_from(taken).unwrap_or(0))
    }
}

/// The receive loop: plays the stream, reconnecting when it breaks, until `stop`. The first
/// attempt's outcome goes to `started`; if it fails, the loop ends.
async fn receive(
    url: Url,
    creds: Option<Credentials>,
    gop: Arc<Mutex<Gop>>,
    mut stop: watch::Receiver<()>,
    started: oneshot::Sender<Result<(), String>>,
) {
    let mut started = Some(started);
    let mut backoff = Duration::from_millis(500);
    loop {
        let played = tokio::select! {
            played = play(&url, creds.clone(), &gop, &mut started) => played,
            _ = stop.changed() => return,
        };
        match played {
            // It played: the next failure starts the backoff again.
            Ok(()) => backoff = Duration::from_millis(500),
            Err(why) => match started.take() {
                Some(started) => {
                    let _ = started.send(Err(why));
                    return;
                }
                None => tracing::warn!("{url}: {why}"),
            },
        }
        // What the old stream left is not grabbed; the next one starts at its key frame.
        if let Ok(decoder) = new_decoder() {
            gop.lock().restart(decoder);
        }
        tracing::info!("{url}: reconnecting in {backoff:?}");
        tokio::select! {
            () = tokio::time::sleep(backoff) => {}
            _ = stop.changed() => return,
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// One session: connects, plays and feeds `gop` until the stream ends (`Ok`) or fails.
/// `started` is told once it plays.
async fn play(
    url: &Url,
    creds: Option<Credentials>,
    gop: &Mutex<Gop>,
    started: &mut Option<oneshot::Sender<Result<(), String>>>,
) -> Result<(), String> {
    let mut session = tokio::time::timeout(CONNECT_TIMEOUT, async {
        let options = SessionOptions::default()
            .creds(creds)
            .user_agent("wildfix drone-agent".into());
        let mut session = Session::describe(url.clone(), options)
            .await
            .map_err(|e| format!("cannot connect: {e}"))?;
        let video = session
            .streams()
            .iter()
            .position(|s| s.media() == "video" && s.encoding_name() == "h264")
            .ok_or_else(|| {
                let found: Vec<String> = session
                    .streams()
                    .iter()
                    .map(|s| format!("{}/{}", s.media(), s.encoding_name()))
                    .collect();
                format!(
                    "no H.264 video stream (it has {})",
                    if found.is_empty() {
                        "none".to_owned()
                    } else {
                        found.join(", ")
                    }
                )
            })?;
        session
            .setup(
                video,
                SetupOptions::default()
                    .transport(Transport::default())
                    .frame_format(FrameFormat::SIMPLE),
            )
            .await
            .map_err(|e| format!("SETUP: {e}"))?;
        session
            .play(PlayOptions::default())
            .await
            .map_err(|e| format!("PLAY: {e}"))?
            .demuxed()
            .map_err(|e| format!("PLAY: {e}"))
    })
    .await
    .map_err(|_| format!("no stream within {CONNECT_TIMEOUT:?}"))??;
    if let Some(started) = started.take() {
        let _ = started.send(Ok(()));
    }
    tracing::info!("{url}: playing");
    let mut clock = Clock::default();
    loop {
        let item = match tokio::time::timeout(STALL, session.next()).await {
            Err(_) => return Err(format!("no frame for {STALL:?}")),
            Ok(None) => return Ok(()),
            Ok(Some(item)) => item.map_err(|e| e.to_string())?,
        };
        match item {
            CodecItem::VideoFrame(frame) => {
                let arrived = UnixMicros::now().0 as i64;
                let taken = clock.capture_time(rtp_micros(frame.timestamp()), arrived);
                let key = frame.is_random_access_point();
                gop.lock().push(frame.into_data(), taken, key);
            }
            CodecItem::Rtcp(rtcp) => {
                let report = rtcp
                    .pkts()
                    .find_map(|p| p.as_sender_report().ok().flatten());
                if let (Some(rtp), Some(report)) = (rtcp.rtp_timestamp(), report) {
                    clock.report(rtp_micros(rtp), ntp_unix_micros(report.ntp_timestamp()));
                }
            }
            _ => {}
        }
    }
}

/// The user name and password of `rtsp://USER:PASSWORD@HOST/PATH`, taken out of the URL:
/// retina sends them as RTSP authentication, and the URL is logged without them.
fn take_credentials(url: &mut Url) -> Option<Credentials> {
    if url.username().is_empty() && url.password().is_none() {
        return None;
    }
    let decode = |s: &str| {
        percent_encoding::percent_decode_str(s)
            .decode_utf8_lossy()
            .into_owned()
    };
    let creds = Credentials {
        username: decode(url.username()),
        password: decode(url.password().unwrap_or_default()),
    };
    // Cannot fail on a URL with a host, which every RTSP camera's has.
    let _ = url.set_username("");
    let _ = url.set_password(None);
    Some(creds)
}

/// An RTP timestamp in µs since the stream's start.
fn rtp_micros(t: retina::Timestamp) -> i64 {
    let micros = i128::from(t.elapsed()) * 1_000_000 / i128::from(t.clock_rate().get());
    i64::try_from(micros).unwrap_or(i64::MAX)
}

/// An NTP timestamp (32.32 fixed point seconds since 1900) in Unix µs.
fn ntp_unix_micros(t: retina::NtpTimestamp) -> i64 {
    let since = t.0.wrapping_sub(retina::UNIX_EPOCH.0);
    let micros = (u128::from(since) * 1_000_000) >> 32;
    i64::try_from(micros).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use openh264::encoder::Encoder;
    use openh264::formats::YUVBuffer;

    const W: usize = 320;
    const H: usize = 240;

    /// Frame `i`: a moving gradient whose mean brightness is `40 + 4 i` (+ 15.5).
    fn frame(i: usize) -> YUVBuffer {
        let mut yuv = vec![128u8; W * H * 3 / 2];
        for (p, y) in yuv[..W * H].iter_mut().enumerate() {
            *y = (40 + 4 * i + (p % W + i) % 32) as u8;
        }
        YUVBuffer::from_vec(yuv, W, H)
    }

    fn mean_of(jpeg: &[u8]) -> f64 {
        let gray = image::load_from_memory(jpeg).expect("a JPEG").to_luma8();
        gray.pixels().map(|p| f64::from(p.0[0])).sum::<f64>() / (W * H) as f64
    }

    #[test]
    fn only_the_newest_frame_is_converted_and_p_frames_decode_from_their_key_frame() {
        let mut encoder = Encoder::new().expect("encoder");
        let units: Vec<(Vec<u8>, bool)> = (0..25)
            .map(|i| {
                let key = i % 10 == 0;
                if key {
                    encoder.force_intra_frame();
                }
                (encoder.encode(&frame(i)).expect("encode").to_vec(), key)
            })
            .collect();
        let mut gop = Gop::new(new_decoder().expect("decoder"));
        let at = |i: usize| UnixMicros(1_000_000 * i as u64);
        // Nothing decodes before a key frame.
        gop.push(units[5].0.clone(), at(5), false);
        assert!(gop.decode_newest().expect("decode").is_none());
        for (i, (unit, key)) in units.iter().enumerate().take(14) {
            gop.push(unit.clone(), at(i), *key);
        }
        // The key frame at 10 made 0-9 useless.
        assert_eq!(gop.pending.len(), 4);
        let begin = std::time::Instant::now();
        let (jpeg, taken) = gop.decode_newest().expect("decode").expect("a frame");
        eprintln!(
            "4 access units decoded, the last one as a JPEG, in {:?}",
            begin.elapsed()
        );
        assert_eq!(taken, at(13));
        assert!((mean_of(&jpeg) - 107.5).abs() < 3.0, "{}", mean_of(&jpeg));
        assert!(
            gop.decode_newest().expect("decode").is_none(),
            "nothing new"
        );
        // P-frames after the grab decode from the decoder's state.
        for (i, (unit, key)) in units.iter().enumerate().skip(14).take(3) {
            gop.push(unit.clone(), at(i), *key);
        }
        let (jpeg, taken) = gop.decode_newest().expect("decode").expect("a frame");
        assert_eq!(taken, at(16));
        assert!((mean_of(&jpeg) - 119.5).abs() < 3.0, "{}", mean_of(&jpeg));
    }

    #[test]
    fn credentials_leave_the_url() {
        let mut url = Url::parse("rtsp://pilot:s%40f+e@10.0.0.5:554/live").expect("url");
        let creds = take_credentials(&mut url).expect("credentials");
        assert_eq!(
            (creds.username.as_str(), creds.password.as_str()),
            ("pilot", "s@f+e")
        );
        assert_eq!(url.as_str(), "rtsp://10.0.0.5:554/live");
        assert!(take_credentials(&mut url).is_none());
    }

    #[test]
    fn capture_times_by_the_least_delay_or_a_sane_sender_report() {
        let mut clock = Clock::default();
        let t0 = 1_700_000_000_000_000;
        // Frames 40 ms apart arriving with 30-80 ms of jitter: all placed at 30 ms.
        for (i, delay) in [80, 30, 50].iter().enumerate() {
            let rtp = i as i64 * 40_000;
            clock.capture_time(rtp, t0 + rtp + delay * 1000);
        }
        assert_eq!(
            clock.capture_time(120_000, t0 + 200_000).0 as i64,
            t0 + 150_000
        );
        // A camera clock 10 ms behind the arrival: believed ...
        clock.report(160_000, t0 + 170_000);
        assert_eq!(
            clock.capture_time(160_000, t0 + 180_000).0 as i64,
            t0 + 170_000
        );
        // ... one an hour off is not.
        clock.report(200_000, t0 - 3_600_000_000);
        assert_eq!(
            clock.capture_time(200_000, t0 + 260_000).0 as i64,
            t0 + 220_000
        );
        assert_eq!(
            ntp_unix_micros(retina::NtpTimestamp(
                retina::UNIX_EPOCH.0 + (3 << 32) + (1 << 31)
            )),
            3_500_000
        );
    }
}
