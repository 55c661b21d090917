//! The pacing loop of every flight, replayed or live: a capture loop takes a photo from its
//! source at each slot of the capture rate (one period after the previous capture), skips
//! those beyond the coordinator's grant, and feeds a bounded queue that a sender drains
//! towards the edge, until the source ends, the run's time is up or a stop. Capture never
//! waits for the network: when the queue is full the oldest frame makes way for the newest,
//! and is reported as dropped. [`Pacing::Lockstep`] captures each frame after the previous
//! answer instead, on one thread. Every photo a source names ends as exactly one row.

use parking_lot::{Condvar, Mutex};
use std::collections::VecDeque;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use wildfix_geo::LatLon;

use crate::link::{EdgeLink, Routing};
use crate::replay::{Pacing, ReplayConfig};
use crate::rows::FrameRow;
use crate::AgentError;

/// A source with no photo at a slot is asked again this often at least, so a photo that
/// arrives is not left to age.
const MAX_POLL: Duration = Duration::from_millis(100);

/// A frame on its way, named for its row.
pub(crate) struct Pending<T> {
    pub seq: u64,
    pub filename: String,
    pub truth: Option<LatLon>,
    pub item: T,
}

impl<T> Pending<T> {
    /// This frame's row when it is not sent.
    pub fn not_sent(&self, why: String) -> FrameRow {
        FrameRow::not_sent(self.seq, &self.filename, self.truth, why)
    }
}

/// What a source has at a capture slot.
pub(crate) enum Next<R> {
    /// A photo to capture.
    Photo(Pending<R>),
    /// Nothing yet (a live camera): asked again shortly.
    #[cfg_attr(not(feature = "autopilot"), allow(dead_code))]
    NotYet,
    /// The source has ended.
    Done,
}

/// The three steps of a flight. `capture` takes the photo due at a slot, reporting the photos
/// it refuses as rows through its argument; `prepare` turns it into what is queued, or its
/// row (boxed, as rows are large); `send` sends a queued frame and makes its row.
pub(crate) struct Steps<C, P, S> {
    pub capture: C,
    pub prepare: P,
    pub send: S,
}

/// Flies `steps` over a link to the edge until the source ends, `duration` has passed or
/// [`ReplayConfig::stop`]; one row per photo captured or refused, in order of `seq`. `on_row`
/// sees each row as soon as it is known (drops before earlier frames' answers).
///
/// # Errors
/// The first error of `capture` (a source that cannot be read any more), after the frames
/// already queued were sent: their rows went to `on_row`.
pub(crate) fn fly<R, T, C, P, S>(
    config: &ReplayConfig,
    duration: Option<Duration>,
    steps: Steps<C, P, S>,
    mut on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError>
where
    T: Send,
    C: FnMut(&mut dyn FnMut(FrameRow)) -> Result<Next<R>, AgentError> + Send,
    P: FnMut(Pending<R>) -> Result<Pending<T>, Box<FrameRow>> + Send,
    S: FnMut(&mut EdgeLink, Pending<T>) -> FrameRow + Send,
{
    let Steps {
        mut capture,
        mut prepare,
        mut send,
    } = steps;
    let mut link = EdgeLink::new(config.link.clone(), config.timeout);
    link.announce(&config.drone_id);
    if !link.wait_for_edge(config.wait_for_edge) {
        tracing::warn!(
            "no edge seen within {:?}; sending anyway",
            config.wait_for_edge
        );
    }
    let stop = &config.stop;
    let end = duration.map(|d| Instant::now() + d);
    // Sleeps until `due`, or the end: whether the run is over.
    let over = |due: Instant| {
        stop.sleep_until(end.map_or(due, |end| end.min(due)))
            || end.is_some_and(|end| Instant::now() >= end)
    };
    let mut rows = Vec::new();
    let mut keep = |row: FrameRow| {
        on_row(&row);
        rows.push(row);
    };
    let captured = match config.pacing {
        Pacing::Lockstep => {
            let mut due = Instant::now();
            loop {
                if over(due) {
                    break Ok(());
                }
                match capture(&mut keep) {
                    Err(e) => break Err(e),
                    Ok(Next::Done) => break Ok(()),
                    Ok(Next::NotYet) => due = Instant::now() + MAX_POLL,
                    Ok(Next::Photo(p)) => keep(match prepare(p) {
                        Ok(p) => send(&mut link, p),
                        Err(row) => *row,
                    }),
                }
            }
        }
        Pacing::Rate(hz) => {
            let period = Duration::from_secs_f64(1.0 / hz);
            let routing = link.routing();
            let queue = Queue::default();
            let (tx, rx) = mpsc::channel::<FrameRow>();
            std::thread::scope(|scope| {
                let sender_tx = tx.clone();
                let queue = &queue;
                scope.spawn(move || {
                    while let Some(p) = queue.pop() {
                        let row = if stop.is_stopped() {
                            p.not_sent("interrupted: stopped before it was sent".into())
                        } else {
                            send(&mut link, p)
                        };
                        // The receiver lives until both threads are done.
                        let _ = sender_tx.send(row);
                    }
                });
                let capturing = scope.spawn(move || {
                    let mut emit = |row: FrameRow| {
                        let _ = tx.send(row);
                    };
                    let mut due = Instant::now();
                    let mut last_sent: Option<Instant> = None;
                    let result = loop {
                        if over(due) {
                            break Ok(());
                        }
                        let p = match capture(&mut emit) {
                            Err(e) => break Err(e),
                            Ok(Next::Done) => break Ok(()),
                            Ok(Next::NotYet) => {
                                due = Instant::now() + MAX_POLL.min(period);
                                continue;
                            }
                            Ok(Next::Photo(p)) => p,
                        };
                        due = Instant::now() + period;
                        if let Some(granted) = throttled(&routing, hz, last_sent) {
                            emit(p.not_sent(format!(
                                "throttled: the coordinator grants {granted:.2} Hz"
                            )));
                            continue;
                        }
                        last_sent = Some(Instant::now());
                        match prepare(p) {
                            Ok(p) => {
                                if let Some(old) = queue.push(p, config.queue_len) {
                                    emit(old.not_sent(
                                        "dropped: queue full, a newer frame replaced it".into(),
                                    ));
                                }
                            }
                            Err(row) => emit(*row),
                        }
                    };
                    queue.close();
                    result
                });
                for row in rx {
                    keep(row);
                }
                capturing
                    .join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
        }
    };
    captured?;
    // Drops are known before earlier frames' answers.
    rows.sort_by_key(|row| row.seq);
    Ok(rows)
}

/// The granted rate when the coordinator allows less than `hz` and the previous frame went
/// out too recently for another one; `None` when this frame may go.
fn throttled(routing: &Routing, hz: f64, last_sent: Option<Instant>) -> Option<f64> {
    let granted = routing.granted_rate_hz().filter(|&g| g < hz)?;
    // 5% slack: capture jitter must not skip frames the grant allows.
    let early = last_sent.is_some_and(|t| t.elapsed().as_secs_f64() < 0.95 / granted);
    early.then_some(granted)
}

/// The queue between capture and sender; `closed` once capture has finished.
struct Queue<T> {
    state: Mutex<(VecDeque<Pending<T>>, bool)>,
    ready: Condvar,
}

impl<T> Default for Queue<T> {
    fn default() -> Self {
        Self {
            state: Mutex::new((VecDeque::new(), false)),
            ready: Condvar::new(),
        }
    }
}

impl<T> Queue<T> {
    /// Adds a frame, returning the one it pushed out when full.
    fn push(&self, pending: Pending<T>, bound: usize) -> Option<Pending<T>> {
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
    fn pop(&self) -> Option<Pending<T>> {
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
