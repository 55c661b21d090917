//! Replaying captured photos as a flight: a capture loop at the camera's rate feeds a bounded
//! queue that a sender drains towards the edge. Capture never waits for the network: when the
//! queue is full the oldest frame makes way for the newest, and is reported as dropped.

use parking_lot::{Condvar, Mutex};
use std::collections::VecDeque;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use wildfix_geo::LatLon;
use wildfix_protocol::{DroneId, Frame};

use crate::link::{EdgeLink, Routing};
use crate::prepare::{build_frame, DEFAULT_MAX_BYTES};
use crate::rows::FrameRow;
use crate::source::Capture;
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

/// How to replay a flight.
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

    fn validate(&self) -> Result<(), AgentError> {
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

/// The granted rate when the coordinator allows less than `hz` and the previous frame went
/// out too recently for another one; `None` when this frame may go.
fn throttled(routing: &Routing, hz: f64, last_sent: Option<Instant>) -> Option<f64> {
    let granted = routing.granted_rate_hz().filter(|&g| g < hz)?;
    // 5% slack: capture jitter must not skip frames the grant allows.
    let early = last_sent.is_some_and(|t| t.elapsed().as_secs_f64() < 0.95 / granted);
    early.then_some(granted)
}

/// A prepared frame waiting for the link.
struct Pending {
    seq: u64,
    filename: String,
    truth: Option<LatLon>,
    frame: Frame,
}

/// The queue between capture and sender; `closed` once capture has finished.
#[derive(Default)]
struct Queue {
    state: Mutex<(VecDeque<Pending>, bool)>,
    ready: Condvar,
}

impl Queue {
    /// Adds a frame, returning the one it pushed out when full.
    fn push(&self, pending: Pending, bound: usize) -> Option<Pending> {
        let mut state = self.state.lock();
        let evicted = if state.0.len() >= bound {
            state.0.pop_front()
        } else {
            None
        };
        state.0.push_back(pending);
        self.ready.notify_one();
        evicted
    }

    fn close(&self) {
        self.state.lock().1 = true;
        self.ready.notify_all();
    }

    /// The oldest frame, waiting for one; `None` once closed and empty.
    fn pop(&self) -> Option<Pending> {
        let mut state = self.state.lock();
        loop {
            if let Some(p) = state.0.pop_front() {
                return Some(p);
            }
            if state.1 {
                return None;
            }
            self.ready.wait(&mut state);
        }
    }
}

/// Replays `captures` to the edge and returns exactly one row per captured frame, in capture
/// order: every capture, or those before [`ReplayConfig::stop`] was set. `on_row` sees each
/// row as soon as it is known (drops before earlier frames' answers).
///
/// # Errors
/// [`AgentError::Invalid`] for a bad configuration. Link problems are not errors: they end up
/// in the rows.
pub fn replay(
    captures: &[Capture],
    config: &ReplayConfig,
    mut on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError> {
    config.validate()?;
    let mut link = EdgeLink::new(config.link.clone(), config.timeout);
    link.announce(&config.drone_id);
    let routing = link.routing();
    if !link.wait_for_edge(config.wait_for_edge) {
        tracing::warn!(
            "no edge seen within {:?}; sending anyway",
            config.wait_for_edge
        );
    }
    // A photo that cannot become a frame is a row at once; boxed, as rows are large.
    let prepare = |seq: u64, capture: &Capture| -> Result<Pending, Box<FrameRow>> {
        let captured_at = UnixMicros::now().0;
        match build_frame(
            capture,
            &config.drone_id,
            seq,
            captured_at,
            config.max_bytes,
        ) {
            Ok(frame) => Ok(Pending {
                seq,
                filename: capture.meta.filename.clone(),
                truth: capture.meta.truth,
                frame,
            }),
            Err(why) => Err(Box::new(FrameRow::not_sent(
                seq,
                &capture.meta.filename,
                capture.meta.truth,
                format!("not sent: {why}"),
            ))),
        }
    };
    let send = |link: &mut EdgeLink, mut p: Pending| {
        let exchange = link.send(&mut p.frame);
        FrameRow {
            captured_at_us: Some(p.frame.capture_time_us),
            ..FrameRow::from_exchange(p.seq, &p.filename, p.truth, &exchange)
        }
    };

    let mut rows: Vec<Option<FrameRow>> = vec![None; captures.len()];
    let mut keep = |row: FrameRow| {
        on_row(&row);
        if let Some(slot) = rows.get_mut(row.seq as usize) {
            *slot = Some(row);
        }
    };
    match config.pacing {
        Pacing::Lockstep => {
            for (seq, capture) in (0u64..).zip(captures) {
                if config.stop.is_stopped() {
                    break;
                }
                match prepare(seq, capture) {
                    Ok(p) => keep(send(&mut link, p)),
                    Err(row) => keep(*row),
                }
            }
        }
        Pacing::Rate(hz) => {
            let queue = Queue::default();
            let (tx, rx) = mpsc::channel::<FrameRow>();
            std::thread::scope(|scope| {
                let sender_tx = tx.clone();
                let queue = &queue;
                scope.spawn(move || {
                    while let Some(p) = queue.pop() {
                        let row = if config.stop.is_stopped() {
                            FrameRow::not_sent(
                                p.seq,
                                &p.filename,
                                p.truth,
                                "interrupted: stopped before it was sent".into(),
                            )
                        } else {
                            send(&mut link, p)
                        };
                        // The receiver lives until both threads are done.
                        let _ = sender_tx.send(row);
                    }
                });
                scope.spawn(move || {
                    let start = Instant::now();
                    let period = Duration::from_secs_f64(1.0 / hz);
                    let mut last_sent: Option<Instant> = None;
                    for (seq, capture) in (0u64..).zip(captures) {
                        let due = start + period.mul_f64(seq as f64);
                        if config.stop.sleep_until(due) {
                            break;
                        }
                        if let Some(granted) = throttled(&routing, hz, last_sent) {
                            let _ = tx.send(FrameRow::not_sent(
                                seq,
                                &capture.meta.filename,
                                capture.meta.truth,
                                format!("throttled: the coordinator grants {granted:.2} Hz"),
                            ));
                            continue;
                        }
                        last_sent = Some(Instant::now());
                        let row = match prepare(seq, capture) {
                            Ok(p) => queue.push(p, config.queue_len).map(|old| {
                                FrameRow::not_sent(
                                    old.seq,
                                    &old.filename,
                                    old.truth,
                                    "dropped: queue full, a newer frame replaced it".into(),
                                )
                            }),
                            Err(row) => Some(*row),
                        };
                        if let Some(row) = row {
                            let _ = tx.send(row);
                        }
                    }
                    queue.close();
                });
                for row in rx {
                    keep(row);
                }
            });
        }
    }
    // Every capture produces exactly one row by construction; a missing one would be a bug,
    // and is still reported rather than lost. After a stop, the frames never captured have none.
    let captured = rows.iter().rposition(Option::is_some).map_or(0, |i| i + 1);
    rows.truncate(captured);
    Ok(rows
        .into_iter()
        .zip(captures)
        .enumerate()
        .map(|(i, (row, c))| {
            row.unwrap_or_else(|| {
                FrameRow::not_sent(
                    i as u64,
                    &c.meta.filename,
                    c.meta.truth,
                    "lost by the agent".into(),
                )
            })
        })
        .collect())
}
