//! Replaying recorded photos as a flight through the agent's pacing loop ([`crate::pace`]):
//! each photo is read and built into a frame at its slot of the camera's rate, and queued for
//! the edge. The flight's settings ([`ReplayConfig`]) are those of live flight too.

use std::time::Duration;

use wildfix_protocol::{DroneId, Frame};

use crate::link::EdgeLink;
use crate::pace::{self, Next, Pending, Steps};
use crate::prepare::{build_frame, DEFAULT_MAX_BYTES};
use crate::rows::FrameRow;
use crate::source::{Capture, IntoCapture};
use crate::stop::Stop;
use crate::AgentError;
use wildfix_geo::UnixMicros;
use wildfix_net::ZenohOptions;

/// When frames are captured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// At this rate in Hz, whatever the link does; frames beyond the rate the coordinator
    /// grants are skipped as "throttled" rows.
    Rate(f64),
    /// Each frame right after the previous one was answered (benchmarks, tests); no throttling.
    Lockstep,
}

/// How to fly, replayed or live.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// This drone's id.
    pub drone_id: DroneId,
    /// The Zenoh session towards the edge.
    pub link: ZenohOptions,
    /// Longest wait for one frame's answer.
    pub timeout: Duration,
    /// How long to wait for an edge to appear before the first frame.
    pub wait_for_edge: Duration,
    /// Capture pacing.
    pub pacing: Pacing,
    /// Byte budget of one encoded image.
    pub max_bytes: usize,
    /// Frames waiting to be sent at most; beyond it the oldest is dropped.
    pub queue_len: usize,
    /// Ends the run early: no frame is captured after it, queued ones become "interrupted"
    /// rows, the one in flight is answered or times out.
    pub stop: Stop,
}

impl ReplayConfig {
    /// Defaults (1 Hz, 2 s timeout, 150 kB frames, a queue of one) for a drone and a link.
    pub fn new(drone_id: DroneId, link: ZenohOptions) -> Self {
        Self {
            drone_id,
            link,
            timeout: Duration::from_secs(2),
            wait_for_edge: Duration::from_secs(5),
            pacing: Pacing::Rate(1.0),
            max_bytes: DEFAULT_MAX_BYTES,
            queue_len: 1,
            stop: Stop::default(),
        }
    }

    /// Whether the settings make sense for any flight.
    pub(crate) fn validate(&self) -> Result<(), AgentError> {
        if let Pacing::Rate(hz) = self.pacing {
            if !(hz.is_finite() && hz > 0.0) {
                return Err(AgentError::Invalid(format!(
                    "rate must be > 0 Hz, got {hz}"
                )));
            }
        }
        if self.queue_len == 0 {
            return Err(AgentError::Invalid(
                "queue length must be at least 1".into(),
            ));
        }
        if self.timeout.is_zero() {
            return Err(AgentError::Invalid("timeout must be > 0".into()));
        }
        Ok(())
    }
}

/// Replays `photos` to the edge and returns exactly one row per captured frame, in capture
/// order: every photo, or those before [`ReplayConfig::stop`] was set. A photo is read when
/// it is due; one that cannot be read is its frame's not-sent row. `on_row` sees each row as
/// soon as it is known (drops before earlier frames' answers).
///
/// # Errors
/// [`AgentError::Invalid`] for a bad configuration. Link problems are not errors: they end up
/// in the rows.
pub fn replay<I>(
    photos: I,
    config: &ReplayConfig,
    on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError>
where
    I: IntoIterator,
    I::IntoIter: Send,
    I::Item: IntoCapture,
{
    config.validate()?;
    let mut photos = (0u64..).zip(photos);
    let capture = |_: &mut dyn FnMut(FrameRow)| {
        let Some((seq, photo)) = photos.next() else {
            return Ok(Next::Done);
        };
        Ok(Next::Photo(match photo.into_capture() {
            Ok(capture) => Pending {
                seq,
                filename: capture.meta.filename.clone(),
                truth: capture.meta.truth,
                item: Ok(capture),
            },
            Err(unread) => Pending {
                seq,
                filename: unread.filename,
                truth: unread.truth,
                item: Err(unread.error.to_string()),
            },
        }))
    };
    // The frame is built at capture, so it is ready when the link is.
    let prepare = |p: Pending<Result<Capture, String>>| {
        let captured_at = UnixMicros::now().0;
        let built = p.item.as_ref().map_err(Clone::clone).and_then(|capture| {
            build_frame(
                capture,
                &config.drone_id,
                p.seq,
                captured_at,
                config.max_bytes,
            )
        });
        match built {
            Ok(frame) => Ok(Pending {
                seq: p.seq,
                filename: p.filename,
                truth: p.truth,
                item: frame,
            }),
            Err(why) => Err(Box::new(p.not_sent(format!("not sent: {why}")))),
        }
    };
    let send = |link: &mut EdgeLink, mut p: Pending<Frame>| {
        let exchange = link.send(&mut p.item);
        FrameRow {
            captured_at_us: Some(p.item.capture_time_us),
            attitude: Some(p.item.attitude),
            altitude: Some(p.item.altitude),
            ..FrameRow::from_exchange(p.seq, &p.filename, p.truth, &exchange)
        }
    };
    let steps = Steps {
        capture,
        prepare,
        send,
    };
    pace::fly(config, None, steps, on_row)
}
