//! The Zenoh side of the edge: frames arrive as queries on `wildfix/uav/*/frame` (drones not
//! assigned to anyone) and `wildfix/uav/*/frame/<this worker>` (drones assigned here), wait in
//! a queue that is fair across drones by engine time, and each is answered exactly once, by
//! its fix or by why there is none.
//!
//! Threads: one dispatcher drains both queryables (decoding is cheap, so malformed, stale and
//! over-grant frames are answered there and never take a queue slot), N workers run the engine
//! (blocking, CPU-bound: never on an async reactor), one thread publishes the status
//! heartbeat, one watches the engine threads (a job over the watchdog withdraws the liveliness
//! token). Zenoh's own runtime does the networking; every call into it here is a blocking
//! `wait()` from our threads.

use std::collections::{HashMap, VecDeque};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

// A panicking engine call is caught; the locks it held do not poison and still guard
// consistent data.
use parking_lot::Mutex;
use wildfix_dataset::summary::{percentile, sorted};
use wildfix_engine::localizer::{Cancel, Localizer, PhotoRequest};
use wildfix_engine::tracking::{Tracker, TrackerParams};
use wildfix_protocol::{
    decode_assignment, decode_frame, encode, keys, Area, DroneClock, DroneId, DropReason,
    EdgeStatus, Fix, FixStatus, Frame, LatencyPercentiles, NoFixCode, WorkerId, MAX_FRAME_BYTES,
    MAX_LISTED_DRONES,
};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::admission::{ClockOffsets, Grants};
use crate::config::ServiceConfig;
use crate::convert;
use crate::fair_queue::{Admitted, Class, Expiring, FairQueue};
use crate::ServiceError;
use wildfix_geo::UnixMicros;

/// How often the dispatcher looks up from an empty queryable to check for shutdown.
const POLL: Duration = Duration::from_millis(50);
/// Processed frames the latency percentiles are taken over.
const LATENCY_WINDOW: usize = 512;
/// A drone unseen for this long has its track forgotten.
const DRONE_IDLE: Duration = Duration::from_secs(60);
/// A drone seen within this window is listed in the heartbeat as served here: short, so a
/// drone moved to another worker stops being listed here within a few heartbeats.
const DRONE_ACTIVE: Duration = Duration::from_secs(5);
/// Frames per second assumed per engine thread before any frame has been timed.
const UNMEASURED_FPS_PER_THREAD: f32 = 2.0;
/// Engine time a drone used counts half after this long in the fair queue: drones are judged
/// on the last few seconds.
const USAGE_HALF_LIFE: Duration = Duration::from_secs(1);
/// Frames of one drone waiting at most: a drone sends one frame at a time, so a newer one
/// means it gave up on the older (which is answered `Dropped{Cancelled}`).
const PER_DRONE_QUEUE: usize = 1;
/// The search ends this long before the drone stops waiting: the drone's timeout started
/// when it sent the frame, so its way here and the answer's way back (a 4G/5G round trip
/// and more) come off it.
const REPLY_MARGIN: Duration = Duration::from_millis(200);

/// When a frame stops being worth working on, by the edge's clock.
#[derive(Debug, Clone, Copy)]
struct Expiry {
    /// Older than `stale_after` since its capture: of no use to the drone's navigation.
    stale: Instant,
    /// Its drone will have stopped waiting (its timeout from receipt, less [`REPLY_MARGIN`]).
    given_up: Instant,
}

impl Expiry {
    /// The frame's expiry, from its receipt, its age at send and its timeout (both measured
    /// on the drone's clock alone).
    fn of(frame: &Frame, received: Instant, stale_after: Duration) -> Self {
        let age_at_send = Duration::from_micros(u64::from(frame.age_at_send_us));
        let wait = Duration::from_millis(u64::from(frame.timeout_ms));
        Self {
            stale: received + stale_after.saturating_sub(age_at_send),
            given_up: received + wait.saturating_sub(REPLY_MARGIN),
        }
    }

    /// When the engine must have answered.
    fn deadline(self) -> Instant {
        self.stale.min(self.given_up)
    }

    /// Why the frame is not worth working on at `now`, if it is not.
    fn passed(self, now: Instant) -> Option<DropReason> {
        if now >= self.stale {
            Some(DropReason::Stale)
        } else if now >= self.given_up {
            Some(DropReason::Cancelled)
        } else {
            None
        }
    }
}

/// A frame waiting for a worker, with the query to answer.
struct Job {
    query: Query,
    frame: Frame,
    received: Instant,
    expiry: Expiry,
    /// Raised when a newer frame of the drone arrives, queued or running.
    cancel: Cancel,
    /// Whether it will search with a prior, as judged at admission.
    class: Class,
}

/// One drone's track; frames of a drone are localized one at a time through its lock.
struct Track {
    tracker: Mutex<Tracker>,
    last_seen: Mutex<Instant>,
    /// Whether its last search that ran to its end gave no fix (so too before its first):
    /// its next frame without a prior of its own relocalizes, whatever the track's prior
    /// says, as the tracker falls back to a search when the prior gives nothing.
    lost: AtomicBool,
}

/// Counters behind the status heartbeat.
#[derive(Default)]
struct Stats {
    /// Receipt to reply, for the latency percentiles.
    latencies_us: VecDeque<u64>,
    /// Engine time alone, for the capacity estimate.
    engine_us: VecDeque<u64>,
    processed: u64,
}

/// Appends to a window of the last [`LATENCY_WINDOW`] values.
fn record(window: &mut VecDeque<u64>, d: Duration) {
    if window.len() == LATENCY_WINDOW {
        window.pop_front();
    }
    window.push_back(u64::try_from(d.as_micros()).unwrap_or(u64::MAX));
}

/// The mean of a window, in milliseconds (0 when empty).
fn mean_ms(window: &VecDeque<u64>) -> f32 {
    if window.is_empty() {
        return 0.0;
    }
    (window.iter().sum::<u64>() as f64 / window.len() as f64 / 1000.0) as f32
}

/// Percentile `p` (0..=100) of sorted milliseconds (0 when empty).
fn percentile_ms(sorted_ms: &[f64], p: f64) -> f32 {
    percentile(sorted_ms, p).unwrap_or(0.0) as f32
}

/// State the threads share.
struct Shared {
    /// This worker, named in every answer.
    worker_id: WorkerId,
    localizer: Arc<Localizer>,
    session: Session,
    stale_after: Duration,
    stopping: AtomicBool,
    queue: FairQueue<Job>,
    stats: Mutex<Stats>,
    tracks: Mutex<HashMap<DroneId, Arc<Track>>>,
    /// The cancel flag of each drone's newest frame while it is queued or running (so at
    /// most `queue_bound` + engine threads of them): the dispatcher raises it when the
    /// drone's next frame is admitted, whatever the engine threads are doing.
    newest: Mutex<HashMap<DroneId, Cancel>>,
    /// Shared with the assignment subscriber's callback.
    grants: Arc<Mutex<Grants>>,
    clocks: Mutex<ClockOffsets>,
    /// When each engine thread's current job started; `None` while it waits for one.
    busy_since: Vec<Mutex<Option<Instant>>>,
    /// The liveliness token `wildfix/edge/<id>`, while declared.
    token: Mutex<Option<LivelinessToken>>,
}

/// A running edge server. Stop it with [`EdgeServer::shutdown`] (dropping it does the same).
pub struct EdgeServer {
    shared: Arc<Shared>,
    config: ServiceConfig,
    started: Instant,
    threads: Vec<JoinHandle<()>>,
    /// Dropped to stop the status and watchdog threads.
    stop_tickers: Vec<mpsc::Sender<()>>,
    /// Follows the coordinator's grants; lives as long as the server.
    _assignments: Subscriber<()>,
}

impl EdgeServer {
    /// Opens the Zenoh session of `config`, declares the frame queryable and the liveliness
    /// token, and starts the worker and status threads. Tunes the process's C allocator for a
    /// long run ([`crate::heap`]).
    ///
    /// # Errors
    /// [`ServiceError::Config`] for a bad configuration, [`ServiceError::Net`] when the
    /// session cannot open (e.g. the listen port is taken), [`ServiceError::Zenoh`] when a
    /// declaration fails.
    pub fn start(config: &ServiceConfig, localizer: Arc<Localizer>) -> Result<Self, ServiceError> {
        config.validate()?;
        crate::heap::bound_heap_growth();
        let session = config.zenoh.open()?;
        let zenoh = |what| move |source| ServiceError::Zenoh { what, source };
        // Both queryables feed one channel, so the dispatcher serves them in arrival order.
        let (queries_tx, queries_rx) = mpsc::channel::<Query>();
        let mut queryables = Vec::new();
        for key in [
            keys::ALL_FRAMES.to_owned(),
            keys::frames_to(&config.worker_id),
        ] {
            let tx = queries_tx.clone();
            queryables.push(
                session
                    .declare_queryable(key)
                    // Any worker can answer any frame on these keys: complete queryables let a
                    // best-matching query go to one worker instead of all of them.
                    .complete(true)
                    .callback(move |query| {
                        // Only fails once the dispatcher is gone, i.e. during shutdown.
                        let _ = tx.send(query);
                    })
                    .wait()
                    .map_err(zenoh("cannot declare a frame queryable"))?,
            );
        }
        drop(queries_tx);
        let token = session
            .liveliness()
            .declare_token(keys::edge(&config.worker_id))
            .wait()
            .map_err(zenoh("cannot declare the liveliness token"))?;
        let shared = Arc::new(Shared {
            worker_id: config.worker_id.clone(),
            localizer,
            session,
            stale_after: config.stale_after(),
            stopping: AtomicBool::new(false),
            queue: FairQueue::new(
                PER_DRONE_QUEUE,
                config.queue_bound,
                USAGE_HALF_LIFE,
                config.worker_threads(),
            ),
            stats: Mutex::new(Stats::default()),
            tracks: Mutex::new(HashMap::new()),
            newest: Mutex::default(),
            grants: Arc::default(),
            clocks: Mutex::new(ClockOffsets::default()),
            busy_since: (0..config.worker_threads())
                .map(|_| Mutex::new(None))
                .collect(),
            token: Mutex::new(Some(token)),
        });
        let assignments = {
            let grants = shared.grants.clone();
            shared
                .session
                .declare_subscriber(keys::ALL_ASSIGNMENTS)
                .callback(
                    move |s: Sample| match decode_assignment(&s.payload().to_bytes()) {
                        Ok(a) => {
                            grants
                                .lock()
                                .grant(&a.drone_id, a.max_frame_rate_hz, Instant::now())
                        }
                        Err(e) => tracing::warn!("ignored assignment on {}: {e}", s.key_expr()),
                    },
                )
                .wait()
                .map_err(zenoh("cannot subscribe to the coordinator's assignments"))?
        };
        let spawn = |name: String, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name)
                .spawn(f)
                .map_err(|e| ServiceError::Config(format!("cannot start a thread: {e}")))
        };
        let mut threads = Vec::new();
        for i in 0..config.worker_threads() {
            let shared = shared.clone();
            threads.push(spawn(
                format!("engine-{i}"),
                Box::new(move || work(&shared, i)),
            )?);
        }
        let dispatcher_shared = shared.clone();
        threads.push(spawn(
            "dispatch".into(),
            Box::new(move || dispatch(&dispatcher_shared, queryables, &queries_rx)),
        )?);
        let (stop_status, stop_rx) = mpsc::channel();
        let (stop_watchdog, watchdog_rx) = mpsc::channel();
        let watchdog_shared = shared.clone();
        let (worker_key, watchdog) = (keys::edge(&config.worker_id), config.watchdog());
        threads.push(spawn(
            "watchdog".into(),
            Box::new(move || watch(&watchdog_shared, &worker_key, watchdog, &watchdog_rx)),
        )?);
        let mut server = Self {
            shared,
            config: config.clone(),
            started: Instant::now(),
            threads,
            stop_tickers: vec![stop_status, stop_watchdog],
            _assignments: assignments,
        };
        let publisher = server
            .shared
            .session
            .declare_publisher(keys::edge_status(&config.worker_id))
            .wait()
            .map_err(zenoh("cannot declare the status publisher"))?;
        let status = server.status_source();
        let period = Duration::from_millis(config.status_period_ms);
        server.threads.push(spawn(
            "status".into(),
            Box::new(move || {
                while let Err(RecvTimeoutError::Timeout) = stop_rx.recv_timeout(period) {
                    match encode(&status.status()) {
                        Ok(bytes) => {
                            if let Err(e) = publisher.put(bytes).wait() {
                                tracing::warn!("status not published: {e}");
                            }
                        }
                        Err(e) => tracing::warn!("status not encoded: {e}"),
                    }
                }
            }),
        )?);
        tracing::info!(
            "edge {} serving {} with {} engine threads",
            config.worker_id,
            keys::ALL_FRAMES,
            config.worker_threads()
        );
        Ok(server)
    }

    /// A heartbeat source whose first frame rate is counted from the server's start.
    fn status_source(&self) -> StatusSource {
        StatusSource {
            shared: self.shared.clone(),
            config: self.config.clone(),
            coverage: coverage(&self.shared.localizer),
            started: self.started,
            last: Mutex::new((self.started, 0)),
        }
    }

    /// The heartbeat as it would be published now (frame rate since the server started).
    pub fn status(&self) -> EdgeStatus {
        self.status_source().status()
    }

    /// Stops serving: frames already received are answered ("edge shutting down" for those
    /// not yet started), the threads are joined and the session closed.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if self.shared.stopping.swap(true, Ordering::SeqCst) {
            return;
        }
        // The liveliness token goes first, so drones stop counting on this edge at once.
        if let Some(token) = self.shared.token.lock().take() {
            if let Err(e) = token.undeclare().wait() {
                tracing::warn!("liveliness token not undeclared: {e}");
            }
        }
        self.stop_tickers.clear();
        for t in self.threads.drain(..) {
            if t.join().is_err() {
                tracing::error!("an edge thread panicked");
            }
        }
        if let Err(e) = self.shared.session.close().wait() {
            tracing::warn!("session not closed cleanly: {e}");
        }
        tracing::info!("edge {} stopped", self.config.worker_id);
    }
}

impl Drop for EdgeServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Computes heartbeats; keeps the previous count to report the rate over the last period.
struct StatusSource {
    shared: Arc<Shared>,
    config: ServiceConfig,
    coverage: Area,
    started: Instant,
    last: Mutex<(Instant, u64)>,
}

impl StatusSource {
    fn status(&self) -> EdgeStatus {
        let (processed, latency_ms, engine_mean_ms) = {
            let stats = self.shared.stats.lock();
            let total = sorted(stats.latencies_us.iter().map(|&us| us as f64 / 1000.0));
            (
                stats.processed,
                LatencyPercentiles {
                    p50: percentile_ms(&total, 50.0),
                    p95: percentile_ms(&total, 95.0),
                    p99: percentile_ms(&total, 99.0),
                },
                mean_ms(&stats.engine_us),
            )
        };
        let now = Instant::now();
        let frames_per_s = {
            let mut last = self.last.lock();
            let dt = now.duration_since(last.0).as_secs_f64();
            let rate = if dt > 0.0 {
                (processed - last.1) as f64 / dt
            } else {
                0.0
            };
            *last = (now, processed);
            rate as f32
        };
        let threads = self.config.worker_threads() as f32;
        // Throughput is threads over the *mean* service time: the rare whole-map searches
        // (a new drone, a lost track) cost seconds and must count in full.
        let capacity_fps = self.config.capacity_fps.unwrap_or(if engine_mean_ms > 0.0 {
            threads * 1000.0 / engine_mean_ms
        } else {
            threads * UNMEASURED_FPS_PER_THREAD
        });
        let mut drones: Vec<DroneId> = self
            .shared
            .tracks
            .lock()
            .iter()
            .filter(|(_, t)| now.duration_since(*t.last_seen.lock()) < DRONE_ACTIVE)
            .map(|(id, _)| id.clone())
            .collect();
        drones.sort_unstable_by(|a, b| a.as_str().cmp(b.as_str()));
        drones.truncate(MAX_LISTED_DRONES);
        let clocks = {
            let mut clocks = self.shared.clocks.lock();
            clocks.forget_idle(now, DRONE_IDLE);
            drones
                .iter()
                .filter_map(|d| {
                    clocks.offset_ms(d).map(|offset_ms| DroneClock {
                        drone_id: d.clone(),
                        offset_ms,
                    })
                })
                .collect()
        };
        EdgeStatus {
            worker_id: self.config.worker_id.clone(),
            capacity_fps,
            coverage: self.coverage,
            frames_per_s,
            queue_depth: u32::try_from(self.shared.queue.len()).unwrap_or(u32::MAX),
            latency_ms,
            drones,
            clocks,
            uptime_s: self.started.elapsed().as_secs(),
        }
    }
}

/// The dispatcher: takes queries off the queryables, refuses what is malformed, queues the rest.
fn dispatch(shared: &Shared, queryables: Vec<Queryable<()>>, queries: &Receiver<Query>) {
    while !shared.stopping.load(Ordering::SeqCst) {
        match queries.recv_timeout(POLL) {
            Ok(query) => admit(shared, query),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                tracing::warn!("frame queryables closed");
                break;
            }
        }
    }
    // No new frames from here on; those that arrived before the stop still get their one answer.
    for queryable in queryables {
        if let Err(e) = queryable.undeclare().wait() {
            tracing::warn!("frame queryable not undeclared: {e}");
        }
    }
    shared.queue.close();
    while let Ok(query) = queries.try_recv() {
        if let Some(frame) = checked_frame(&query) {
            let fix = shutting_down(shared, &frame, Instant::now());
            answer(shared, &query, &fix);
        }
    }
}

/// The frame of a query, or `None` after refusing the query with the reason.
fn checked_frame(query: &Query) -> Option<Frame> {
    let refuse = |reason: String| {
        tracing::debug!("refused {}: {reason}", query.key_expr());
        if let Err(e) = query.reply_err(reason).wait() {
            tracing::warn!("refusal not sent: {e}");
        }
        None
    };
    let key_drone = match keys::drone_id_from_frame_key(query.key_expr().as_str()) {
        Ok(id) => id,
        Err(e) => return refuse(e.to_string()),
    };
    let Some(payload) = query.payload() else {
        return refuse("malformed frame: no payload".into());
    };
    // Checked before touching the bytes: a huge payload must not be copied into one buffer.
    if payload.len() > MAX_FRAME_BYTES {
        return refuse(format!(
            "malformed frame: {} bytes exceed the limit of {MAX_FRAME_BYTES}",
            payload.len()
        ));
    }
    match decode_frame(&payload.to_bytes()) {
        Ok(frame) if frame.drone_id == key_drone => Some(frame),
        Ok(frame) => refuse(format!(
            "malformed frame: drone {} sent on the key of drone {key_drone}",
            frame.drone_id
        )),
        Err(e) => refuse(format!("malformed frame: {e}")),
    }
}

fn admit(shared: &Shared, query: Query) {
    let received = Instant::now();
    let received_us = UnixMicros::now().0;
    let Some(frame) = checked_frame(&query) else {
        return;
    };
    let drone = frame.drone_id.clone();
    shared.clocks.lock().sample(
        &drone,
        frame
            .capture_time_us
            .saturating_add(u64::from(frame.age_at_send_us)),
        received_us,
        received,
    );
    // Already too old when it left the drone, or beyond the coordinator's grant: answered at
    // once, at no engine cost.
    let expiry = Expiry::of(&frame, received, shared.stale_after);
    let refusal = expiry.passed(received).or_else(|| {
        (shared.grants.lock().over_grant(&drone, received).is_some())
            .then_some(DropReason::OverRate)
    });
    if let Some(reason) = refusal {
        let fix = convert::dropped(
            &frame,
            &shared.worker_id,
            reason,
            convert::latency(Duration::ZERO, None, received.elapsed()),
        );
        answer(shared, &query, &fix);
        return;
    }
    // The newest frame wins: the drone gave up on its older one, queued or in the engine.
    let cancel = Cancel::default();
    if let Some(older) = shared.newest.lock().insert(drone.clone(), cancel.clone()) {
        older.cancel();
    }
    let class = class_of(shared, &frame);
    let job = Job {
        query,
        frame,
        received,
        expiry,
        cancel,
        class,
    };
    // An older frame made way: the drone's own (it moved on), or at the total bound one of
    // the drone with the most queued.
    let Admitted::Displaced(refused) = shared.queue.push(&drone, job, class) else {
        return;
    };
    forget_newest(shared, &refused.frame.drone_id, &refused.cancel);
    let reason = if refused.frame.drone_id == drone {
        DropReason::Cancelled
    } else {
        DropReason::QueueFull
    };
    let fix = convert::dropped(
        &refused.frame,
        &shared.worker_id,
        reason,
        convert::latency(refused.received.elapsed(), None, refused.received.elapsed()),
    );
    answer(shared, &refused.query, &fix);
}

/// Whether `frame` will be searched with a prior (its own, or its drone's track at its
/// time, the drone's last search having fixed it) or relocalize. A tracker busy with the
/// drone's previous frame is not waited for: a drone fixed last time counts as tracked.
fn class_of(shared: &Shared, frame: &Frame) -> Class {
    // Looked up, not created: a client making up drone ids costs no state here (a new
    // drone has no track yet, so it relocalizes).
    let track = shared.tracks.lock().get(&frame.drone_id).cloned();
    let relocalizing = frame.prior.is_none()
        && track.is_none_or(|track| {
            track.lost.load(Ordering::SeqCst)
                || track
                    .tracker
                    .try_lock()
                    .is_some_and(|tracker| tracker.prior(track_time(frame)).is_none())
        });
    if relocalizing {
        Class::Relocalization
    } else {
        Class::Tracked
    }
}

/// The frame's capture time on its drone's clock, in seconds: consistent per drone, which
/// is all a track's velocity needs.
fn track_time(frame: &Frame) -> f64 {
    frame.capture_time_us as f64 / 1e6
}

fn shutting_down(shared: &Shared, frame: &Frame, received: Instant) -> Fix {
    Fix {
        drone_id: frame.drone_id.clone(),
        seq: frame.seq,
        worker_id: shared.worker_id.clone(),
        status: FixStatus::NoFix {
            code: NoFixCode::Internal,
            reason: "edge shutting down".into(),
        },
        latency: convert::latency(Duration::ZERO, None, received.elapsed()),
    }
}

/// Past its deadline a job is answered `Dropped` without running (see [`process`]).
impl Expiring for Job {
    fn expires(&self) -> Option<Instant> {
        Some(self.expiry.deadline())
    }
}

/// The part of the map this worker's engine holds.
fn coverage(localizer: &Localizer) -> Area {
    let (nw, se) = localizer.index().map.bounds();
    Area {
        north_west: nw,
        south_east: se,
    }
}

/// Engine thread `index`: runs queued frames until the queue is closed and empty, reporting
/// each one's engine time to the queue and its start to the watchdog.
fn work(shared: &Shared, index: usize) {
    while let Some(job) = shared.queue.pop() {
        let start = Instant::now();
        *shared.busy_since[index].lock() = Some(start);
        let Job {
            query,
            frame,
            received,
            expiry,
            cancel,
            class,
        } = job;
        let running = Running {
            queue: &shared.queue,
            drone: frame.drone_id.clone(),
            class,
            start,
        };
        let fix = process(shared, frame, received, expiry, &cancel);
        forget_newest(shared, &running.drone, &cancel);
        *shared.busy_since[index].lock() = None;
        drop(running);
        answer(shared, &query, &fix);
    }
}

/// A job an engine thread took off the queue: reported finished when dropped, so even a
/// thread that panics gives its relocalization slot back.
struct Running<'a> {
    queue: &'a FairQueue<Job>,
    drone: DroneId,
    class: Class,
    start: Instant,
}

impl Drop for Running<'_> {
    fn drop(&mut self) {
        self.queue
            .finished(&self.drone, self.class, self.start.elapsed());
    }
}

/// The watchdog: withdraws the liveliness token `key` while any engine job has run longer
/// than `limit`, and declares it again once none has; until `stop` is dropped.
fn watch(shared: &Shared, key: &str, limit: Duration, stop: &Receiver<()>) {
    let period = (limit / 5).clamp(Duration::from_millis(10), Duration::from_secs(1));
    while let Err(RecvTimeoutError::Timeout) = stop.recv_timeout(period) {
        let now = Instant::now();
        let stuck = shared
            .busy_since
            .iter()
            .any(|b| b.lock().is_some_and(|t| now.duration_since(t) > limit));
        let mut token = shared.token.lock();
        // Shutdown takes the token under this lock after raising the flag: never re-declared.
        if shared.stopping.load(Ordering::SeqCst) {
            return;
        }
        match (stuck, token.is_some()) {
            (true, true) => {
                tracing::warn!("an engine job is over the {limit:?} watchdog: {key} withdrawn");
                if let Some(Err(e)) = token.take().map(|t| t.undeclare().wait()) {
                    tracing::warn!("liveliness token not undeclared: {e}");
                }
            }
            (false, false) => match shared.session.liveliness().declare_token(key).wait() {
                Ok(t) => {
                    tracing::info!("engine jobs back within the watchdog: {key} declared");
                    *token = Some(t);
                }
                Err(e) => tracing::warn!("liveliness token not declared again: {e}"),
            },
            _ => {}
        }
    }
}

/// Forgets `drone`'s newest-frame flag once its frame has ended, unless a newer frame
/// replaced it already.
fn forget_newest(shared: &Shared, drone: &DroneId, cancel: &Cancel) {
    let mut newest = shared.newest.lock();
    if newest.get(drone) == Some(cancel) {
        newest.remove(drone);
    }
}

fn process(
    shared: &Shared,
    frame: Frame,
    received: Instant,
    expiry: Expiry,
    cancel: &Cancel,
) -> Fix {
    let queued = received.elapsed();
    if shared.stopping.load(Ordering::SeqCst) {
        return shutting_down(shared, &frame, received);
    }
    // Stale, or its drone gave up or moved on while it waited: not run.
    let passed = expiry
        .passed(Instant::now())
        .or_else(|| cancel.is_cancelled().then_some(DropReason::Cancelled));
    if let Some(reason) = passed {
        return convert::dropped(
            &frame,
            &shared.worker_id,
            reason,
            convert::latency(queued, None, received.elapsed()),
        );
    }
    let (drone_id, seq) = (frame.drone_id.clone(), frame.seq);
    let t = track_time(&frame);
    let track = track_of(shared, &drone_id);
    // The search ends when the answer stops being of use, or at the drone's newer frame.
    let request = PhotoRequest {
        cancel: cancel.clone(),
        ..convert::photo_request(frame, expiry.deadline())
    };
    let localized = catch_unwind(AssertUnwindSafe(|| {
        let mut tracker = track.tracker.lock();
        let outcome = tracker.localize(&shared.localizer, &request, t);
        // A search cut short by the drone's next frame says nothing of its track.
        if !cancel.is_cancelled() {
            track.lost.store(outcome.result.is_err(), Ordering::SeqCst);
        }
        let velocity = outcome.result.is_ok().then(|| tracker.velocity()).flatten();
        let status = convert::sanitized(convert::fix_status(&outcome, velocity));
        (outcome, status)
    }));
    let (outcome, status) = match localized {
        Ok((outcome, status)) => (Some(outcome), status),
        Err(_) => {
            tracing::error!("engine panicked on {drone_id} #{seq}");
            (
                None,
                FixStatus::NoFix {
                    code: NoFixCode::Internal,
                    reason: "engine failure".into(),
                },
            )
        }
    };
    let total = received.elapsed();
    {
        let mut stats = shared.stats.lock();
        stats.processed += 1;
        record(&mut stats.latencies_us, total);
        // A search cut short by its drone's newer frame says nothing of what a frame costs.
        if !cancel.is_cancelled() {
            record(&mut stats.engine_us, total.saturating_sub(queued));
        }
    }
    Fix {
        drone_id,
        seq,
        worker_id: shared.worker_id.clone(),
        status,
        latency: convert::latency(queued, outcome.as_ref(), total),
    }
}

/// The drone's track, created on its first frame; tracks idle for long are forgotten.
fn track_of(shared: &Shared, drone: &DroneId) -> Arc<Track> {
    let now = Instant::now();
    let mut tracks = shared.tracks.lock();
    tracks.retain(|_, t| now.duration_since(*t.last_seen.lock()) < DRONE_IDLE);
    let track = tracks
        .entry(drone.clone())
        .or_insert_with(|| {
            Arc::new(Track {
                tracker: Mutex::new(Tracker::new(TrackerParams::default())),
                last_seen: Mutex::new(now),
                lost: AtomicBool::new(true),
            })
        })
        .clone();
    *track.last_seen.lock() = now;
    track
}

/// Replies to the query and publishes the fix on the drone's fix key.
fn answer(shared: &Shared, query: &Query, fix: &Fix) {
    let bytes = match encode(fix) {
        Ok(bytes) => bytes,
        Err(e) => {
            // Unreachable after `sanitized`, but the frame must still get its answer.
            tracing::error!("fix not encodable: {e}");
            if let Err(e) = query.reply_err(format!("internal error: {e}")).wait() {
                tracing::warn!("reply not sent: {e}");
            }
            return;
        }
    };
    if let Err(e) = query.reply(query.key_expr().clone(), bytes.clone()).wait() {
        tracing::warn!("reply to {} #{} not sent: {e}", fix.drone_id, fix.seq);
    }
    if let Err(e) = shared.session.put(keys::fix(&fix.drone_id), bytes).wait() {
        tracing::warn!("fix of {} #{} not published: {e}", fix.drone_id, fix.seq);
    }
}
